"""Any Gymnasium environment as a task: evolve a policy that maximizes the episode return.

A generation's population of P policies plays ``episodes`` episodes each in one Gymnasium
vector env of P x episodes copies (``gymnasium.make_vec``): the env's own vectorized
implementation where its spec has a ``vector_entry_point`` (CartPole), else ``"sync"`` (a
``SyncVectorEnv`` of ordinary envs). Copy ``i * episodes + e`` plays episode ``e`` of
individual ``i``. Sources: Gymnasium's documentation of ``gymnasium.make_vec``, of its vector
envs and their autoreset modes (https://farama.org/Vector-Autoreset-Mode), and of its spaces.

- **Reset seeds.** Every generation resets the vector env once, with a seed ``s`` drawn from
  ``numpy.random.SeedSequence([run seed, generation])``. A sync vector env takes a seed per
  copy: episode ``e`` of every individual is reset with ``s + e``, so the individuals of a
  generation meet the same start states (common random numbers: selection compares policies,
  not luck) and an individual's returns do not depend on its row. A native vector env takes
  one seed, ``reset(seed=s)``, and draws every copy's start from one generator, so there copy
  ``j`` gets the ``j``-th draw. Fitness is thus a deterministic function of the population, the
  run's seed and the generation, which the task counts itself and keeps in its state
  (checkpointed), so a resumed run ends as the uninterrupted one. Every generation meets new
  start states.
- **Finished episodes.** Each copy plays one episode: its rewards count until it terminates or
  is truncated, after that they are masked out (with the default ``NEXT_STEP`` autoreset, the
  step after the end is the copy's reset, reward 0, and later steps belong to an episode
  nobody scores). A sync vector env's finished copies are not stepped at all (the task steps
  its live sub-envs itself); a native vector env steps all copies in one array operation, so
  there the loop only stops when every copy is done. The loop also stops after
  ``max_episode_steps``, the cap Gymnasium's ``TimeLimit`` enforces too.
- **Fitness** is a transform of each individual's mean return, since roulette selection needs
  non-negative values: ``"shift"``, the return minus the population's smallest (the worst scores
  0), or ``"ranks"``, the rank divided by P - 1 (ties ordered by row). These returns (less
  ``reward_shift`` a step, below) are what is logged (``return_best``, ``return_mean``,
  ``return_min``) and reported. ``reward_shift`` is subtracted from every training step's
  reward (never from the test episodes'): ARS's authors subtract the survival bonus of Hopper,
  Walker2d and Ant (1 a step) this way, so that merely staying up earns nothing and selection
  sees the forward motion.
- **The test episodes.** Each generation's champion (its fittest policy, or with
  ``run.champion = "centre"`` the optimizer's centre, as ARS's paper tests theta) also plays
  ``test_episodes`` episodes reset with ``seed = test_seed``, the same every generation, with
  the statistics the generation was evaluated with, so its mean test return (``return_test``)
  compares policies across generations, as neither the transformed fitness nor a training
  return on that generation's start states can: the run's best policy is the one with the
  highest test return (``merit``), the run is solved when it reaches ``success_return`` (the
  spec's ``reward_threshold`` unless the recipe says otherwise), and ``neuroevo replay RUN_DIR``
  plays these episodes by default (``neuroevo.replay``). They are not counted as training
  episodes.
- **Observation normalization** (``normalize_observations``): observations are standardized by
  running mean and variance over every observation the live copies have seen (as ARS's V2)
  and clipped to +-5 standard deviations. The statistics are frozen for a generation and
  updated after it, so every individual of a generation sees the same transform. Each copy's
  observations are summed on their own (count, mean and sum of squared deviations, Welford's
  update), and pooled into the running statistics after the generation (Chan, Golub and
  LeVeque's parallel update).
  They are in the task state (the checkpoint), and the ones a best policy was evaluated with
  are saved with it in ``best.pt`` (``policy_state``).
- **Across processes.** Under torchrun a run's population is split over the processes: each
  evaluates its rows (`records`: a row's mean return and its observations' moments), and every
  process combines the whole population's rows (`conclude`: the fitness transform, the
  statistics' update); the processes share the champion's test episodes too
  (`champion_return`), so a run with a sync vector env ends exactly as in one process. A
  native vector env's copies draw their start states together, so there a process's copies
  meet other start states than the same rows in one process: such a run is a function of the
  seed and the number of processes.
"""
import importlib
import math
import tomllib
import warnings
from dataclasses import dataclass

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import SyncVectorEnv
from torch import nn

from neuroevo import distributed
from neuroevo.controllers import BatchedLinear
from neuroevo.modules import ModuleController
from neuroevo.plots import panels
from neuroevo.recipe import MAX_HIDDEN, MAX_STEPS, RecipeError, SettingError, check_settings, setting
from neuroevo.recurrent import CONTROLLERS, build_controller
from neuroevo.rollouts.eager import bound_controller
from neuroevo.tasks.protocol import StatefulTask

POLICIES = (*CONTROLLERS, "linear", "module")  # "mlp", "elman", "fully_recurrent", "linear", "module"
TRANSFORMS = ("shift", "ranks")
OBSERVATION_CLIP = 5.0  # standard deviations; keeps a rare extreme observation from saturating the net
# Bytes of one copy of a vector env: an env's own vectorized implementation holds a copy in a
# few array entries; a sync vector env holds a whole env (a LunarLander Box2D world: 110 KB)
COPY_BYTES = {True: 2**10, False: 2**17}


def parse_env_kwargs(items):
    """``["key=value", ...]`` (values read as TOML) to the env's keyword arguments. A list of
    strings because the run folder's recipe.toml holds scalars and lists only."""
    kwargs = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise SettingError("env_kwargs", f"entries are 'key=value', got {item!r}")
        try:
            kwargs[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            kwargs[key.strip()] = raw.strip()  # a bare word: a string
    return kwargs


def make_vector_env(env_id, num_envs, env_kwargs=None, max_episode_steps=None, **make_kwargs):
    """``gymnasium.make_vec`` of ``num_envs`` copies, the env's own vectorized implementation
    where it has one (``max_episode_steps`` None: the spec's); a bad id or keyword is one
    ``RecipeError`` line."""
    limit = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    try:
        spec = gymnasium.spec(env_id)
        if is_mujoco(spec):
            mujoco_warnings_to_python()
        mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
        return gymnasium.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode,
                                  **limit, **(env_kwargs or {}), **make_kwargs)
    except (gymnasium.error.Error, ImportError, TypeError, ValueError) as error:  # a missing extra: ImportError
        raise RecipeError(f"task.env_id {env_id!r}: {error}") from None
    except Exception as error:  # noqa: BLE001 - the env's own constructor, any failure of it
        raise RecipeError(f"task.env_id {env_id!r} could not be made ({type(error).__name__}: {error})") from None


def is_mujoco(spec):
    """Whether the env of ``spec`` is one of Gymnasium's MuJoCo envs."""
    return isinstance(spec.entry_point, str) and spec.entry_point.startswith("gymnasium.envs.mujoco")


def mujoco_warnings_to_python():
    """Send MuJoCo's warnings through Python's ``warnings`` (whose default filter shows a message
    once), unless the program installed a handler of its own. By itself MuJoCo prints each
    warning and appends it to MUJOCO_LOG.TXT in the working folder, for every copy of a vector
    env (HalfCheetah's model warns of a deprecated XML attribute as it is compiled)."""
    import mujoco

    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(lambda message: warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2))


def observation_size(space):
    if not isinstance(space, spaces.Box):
        raise RecipeError(f"task.env_id: unsupported observation space {space}: the policies read a Box")
    return math.prod(space.shape)


@dataclass
class ActionMap:
    """A policy's outputs to actions of ``space``: for ``Discrete(n)`` the argmax of n outputs
    (plus the space's ``start``); for a ``Box`` one output per entry, clipped to [-1, 1] and
    scaled affinely onto [low, high] (the bounds must be finite). The networks' outputs lie in
    [-1, 1]; an output beyond (a linear policy's are unbounded) acts as the bound it passes."""

    space: spaces.Space

    def __post_init__(self):
        if isinstance(self.space, spaces.Discrete):
            self.n_outputs = int(self.space.n)
        elif isinstance(self.space, spaces.Box):
            if not (np.isfinite(self.space.low).all() and np.isfinite(self.space.high).all()):
                raise RecipeError(f"task.env_id: unsupported action space {self.space}: a Box needs finite bounds")
            self.n_outputs = math.prod(self.space.shape)
        else:
            raise RecipeError(f"task.env_id: unsupported action space {self.space}: Discrete or Box only")

    def __call__(self, outputs):
        """``(N, n_outputs)`` numpy outputs to ``N`` actions (a Box's computed in float64)."""
        if isinstance(self.space, spaces.Discrete):
            return outputs.argmax(-1) + int(self.space.start)
        low, high = self.space.low, self.space.high
        outputs = np.clip(np.asarray(outputs, np.float64), -1.0, 1.0)
        unit = (outputs.reshape(len(outputs), *self.space.shape) + 1.0) / 2.0
        return (low + unit * (high - low)).astype(self.space.dtype)


class ObservationNormalizer:
    """Running mean and variance of observations, float64 (Chan, Golub and LeVeque's parallel
    update), and the standardization they give, clipped to +-``OBSERVATION_CLIP``. With no
    observation seen yet it is the identity."""

    def __init__(self, size):
        self.count, self.mean, self.var = 0, np.zeros(size), np.ones(size)

    def update(self, count, mean, m2):
        """Take in ``count`` more observations, given by their mean and their sum of squared
        deviations from it ``m2`` (Chan, Golub and LeVeque's update of two sets)."""
        if not count:
            return
        merged = self.count + count
        delta = mean - self.mean
        m2 = self.var * self.count + m2 + delta ** 2 * self.count * count / merged
        self.mean, self.var, self.count = self.mean + delta * count / merged, m2 / merged, merged

    def __call__(self, observations):
        if self.count == 0:
            return observations
        scaled = (observations - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(scaled, -OBSERVATION_CLIP, OBSERVATION_CLIP)

    def copy(self):
        twin = ObservationNormalizer(len(self.mean))
        twin.load_state_dict(self.state_dict())
        return twin

    def state_dict(self):
        return {"count": self.count, "mean": torch.from_numpy(self.mean.copy()),
                "var": torch.from_numpy(self.var.copy())}

    def load_state_dict(self, state):
        """Restore a ``state_dict()``; ``ValueError`` naming what is wrong with one that is not
        this normalizer's (a count >= 0, a finite float64 mean and a variance >= 0 of its size)."""
        size = (len(self.mean),)
        if not isinstance(state, dict) or set(state) != {"count", "mean", "var"}:
            raise ValueError("the observation statistics are not a normalizer's state")
        count, mean, var = state["count"], state["mean"], state["var"]
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ValueError(f"the observation count must be an integer >= 0, got {count!r}")
        for name, values in (("mean", mean), ("variance", var)):
            if not isinstance(values, torch.Tensor) or values.shape != size or values.dtype != torch.float64 \
                    or not bool(torch.isfinite(values).all()):
                raise ValueError(f"the observations' {name} must be finite float64 values of shape {size}")
        if bool((var < 0).any()):
            raise ValueError("the observations' variance must be >= 0")
        self.count = count
        self.mean, self.var = mean.numpy().copy(), var.numpy().copy()


def pooled_moments(counts, means, m2s, axis=0):
    """The count, mean and sum of squared deviations ``m2`` of sets of observations together,
    from each set's (``counts`` broadcast against ``means``; sets along ``axis``): the mean of
    the means weighted by the counts, and the sets' ``m2`` plus their means' squared deviations
    from it, which is free of the cancellation of a sum of squares about zero."""
    count = counts.sum(axis)
    mean = (counts * means).sum(axis) / np.maximum(count, 1)
    m2 = m2s.sum(axis) + (counts * (means - np.expand_dims(mean, axis)) ** 2).sum(axis)
    return count, mean, m2


class ObservationMoments:
    """What each copy of a vector env observes while it plays, as its count, mean and sum of
    squared deviations ``m2`` (Welford's update, float64): `episode_returns` hands it every
    step's observations (its ``observe``). ``per_individual`` pools each individual's episodes,
    so an individual's moments depend on its own episodes alone."""

    def __init__(self, copies, size):
        self.count = np.zeros((copies, 1))
        self.mean, self.m2 = np.zeros((copies, size)), np.zeros((copies, size))

    def __call__(self, observations, live):
        x = observations[live].astype(np.float64)
        count = self.count[live] + 1
        delta = x - self.mean[live]
        mean = self.mean[live] + delta / count
        self.m2[live] += delta * (x - mean)
        self.mean[live], self.count[live] = mean, count

    def per_individual(self, episodes):
        """``(P, 1 + 2 n)``: each individual's count, mean and ``m2`` over its episodes."""
        copies, size = self.mean.shape
        count, mean, m2 = pooled_moments(*(values.reshape(copies // episodes, episodes, -1)
                                           for values in (self.count, self.mean, self.m2)), axis=1)
        return np.concatenate((count, mean, m2), 1)


def step_live(vec, actions, live):
    """One step of the copies still playing. A ``SyncVectorEnv``'s finished copies are skipped
    (its sub-envs stepped one by one, as it does itself); other vector envs step every copy."""
    if not isinstance(vec, SyncVectorEnv):
        observations, rewards, terminated, truncated, _ = vec.step(actions)
        return observations, rewards, terminated | truncated
    n = vec.num_envs
    observations = np.zeros((n, *vec.single_observation_space.shape), vec.single_observation_space.dtype)
    rewards, done = np.zeros(n), np.ones(n, bool)
    for i in np.flatnonzero(live):
        observations[i], rewards[i], terminated, truncated, _ = vec.envs[i].step(actions[i])
        done[i] = terminated or truncated
    return observations, rewards, done


def episode_returns(vec, policy, population, episodes, seed, max_steps, normalizer=None, observe=None,
                    reward_shift=0.0):
    """``(P, episodes)`` float64 returns of one episode per copy of ``vec`` (P x episodes copies),
    reset with ``seed``, at most ``max_steps`` steps, each step's reward less ``reward_shift``.
    ``normalizer`` maps observations before the policy sees them; ``observe(observations,
    live)`` is handed every step's raw ``(copies, n)`` observations and the mask of the copies
    still playing."""
    size = len(population)
    if vec.num_envs != size * episodes:
        raise ValueError(f"the vector env has {vec.num_envs} copies, {size} x {episodes} needed")
    actions_of = ActionMap(vec.single_action_space)
    observations, _ = vec.reset(seed=reset_seeds(vec, seed, size, episodes))
    returns, live = np.zeros(vec.num_envs), np.ones(vec.num_envs, bool)
    memory = policy.initial_memory(size * episodes).view(size, episodes, -1)
    with torch.no_grad():
        forward = bound_controller(policy, population)
        for _ in range(max_steps):
            flat = observations.reshape(vec.num_envs, -1)
            if observe is not None:
                observe(flat, live)
            inputs = torch.as_tensor(normalizer(flat.astype(np.float64)) if normalizer else flat, dtype=torch.float32)
            outputs, memory = forward(inputs.view(size, episodes, -1), memory)
            actions = actions_of(outputs.reshape(vec.num_envs, -1).numpy())
            observations, rewards, done = step_live(vec, actions, live)
            np.add(returns, rewards - reward_shift, out=returns, where=live)
            live[done] = False
            if not live.any():
                break
    return returns.reshape(size, episodes)


def reset_seeds(vec, seed, size, episodes):
    """A sync vector env's copies get one seed each: ``seed + e`` for episode ``e`` of every
    individual, so that all individuals meet the same start states (common random numbers);
    a native vector env takes one seed for all its copies."""
    if not isinstance(vec, SyncVectorEnv):
        return seed
    return [seed + e for _ in range(size) for e in range(episodes)]


def generation_seed(run_seed, generation):
    """The reset seed of a generation's vector env, from the run's seed and the generation."""
    return int(np.random.SeedSequence([run_seed, generation]).generate_state(1)[0] >> 1)


def returns_to_fitness(returns, transform):
    """(P,) mean returns to non-negative fitness for roulette selection (float64 tensor)."""
    returns = torch.as_tensor(returns, dtype=torch.float64)
    if transform == "shift":
        return returns - returns.min()
    ranks = torch.empty_like(returns)
    ranks[torch.argsort(returns, stable=True)] = torch.arange(len(returns), dtype=torch.float64)
    return ranks / max(len(returns) - 1, 1)


class FitnessClosure:
    """``optimizer.step(closure)`` for a training loop: each call plays ``episodes`` episodes of
    every individual in ``env`` (a vector env of P x episodes copies), reset with the seed of
    its call count, and returns the transformed fitness; the ``(P,)`` mean returns of the
    last call (each step's reward less ``reward_shift``) are ``last_returns``. ``policy`` is a
    `neuroevo.controllers.Controller` (a ``torch.nn`` module as `neuroevo.ModuleController`),
    ``population`` its ``(P, n_weights)`` genomes."""

    def __init__(self, env, policy, population, *, episodes=1, transform="shift", seed=0,
                 max_steps=None, reward_shift=0.0):
        if transform not in TRANSFORMS:
            raise ValueError(f"transform must be one of {TRANSFORMS}, got {transform!r}")
        self.env, self.policy, self.population = env, policy, population
        self.episodes, self.transform, self.seed = episodes, transform, seed
        self.reward_shift = reward_shift
        self.max_steps = max_steps or env.spec.max_episode_steps
        if not self.max_steps:
            raise ValueError(f"{env.spec.id} has no max_episode_steps: pass max_steps")
        self.calls, self.last_returns = 0, None

    def __call__(self):
        returns = episode_returns(self.env, self.policy, self.population, self.episodes,
                                  generation_seed(self.seed, self.calls), self.max_steps,
                                  reward_shift=self.reward_shift)
        self.calls += 1
        self.last_returns = returns.mean(1)
        return returns_to_fitness(self.last_returns, self.transform)


def fitness_closure(env, policy, population, **settings):
    """(env, policy, population) -> a `FitnessClosure`; ``env`` an env id makes the vector env."""
    if isinstance(env, str):
        env = make_vector_env(env, len(population) * settings.get("episodes", 1),
                              max_episode_steps=settings.get("max_steps"))
    return FitnessClosure(env, policy, population, **settings)


@dataclass
class GymnasiumTask(StatefulTask):
    """Evolve a policy for the Gymnasium env ``env_id`` (see the module docstring).

    ``policy = "mlp"``: the paper's network (`neuroevo.BatchedMLP`, ``hidden`` bipolar-sigmoid
    units, outputs in [-1, 1]); ``"elman"`` or ``"fully_recurrent"``: a controller with memory
    (`neuroevo.recurrent`, ``hidden`` recurrent units), its memory zero at the start of every
    episode and carried from step to step within it; ``policy = "linear"``: the static linear
    policy of ARS (Mania, Guy and Recht 2018; `neuroevo.BatchedLinear`), the outputs M x of the
    (normalized) observation x, no bias, no squashing, ``hidden`` unused; ``policy = "module"``:
    the ``nn.Module`` that ``module`` (``"package.module:function"``) returns when called with
    (observation size, action outputs), its parameters laid end to end as the genome.
    ``max_episode_steps = 0`` and an unset ``success_return`` take the env spec's values
    (written out in the run's recipe.toml).

    Every policy's outputs pass the `ActionMap`: for a ``Box``, each is clipped to [-1, 1] and
    scaled onto [low, high]. On the [-1, 1] boxes of the MuJoCo locomotion envs (Swimmer, Hopper,
    HalfCheetah, Walker2d) the linear policy thus hands the env clip(M x, -1, 1) (the affine map
    is the identity there, up to the rounding of 1 + y for |y| < 2**-29). MuJoCo clamps the
    controls to the same range (the actuators' ctrlrange) in the simulation, so the clip changes
    only the env's control cost, which is computed on the action the env is handed: an entry
    beyond [-1, 1] costs what the bound costs, where the ARS authors' code, handing M x over
    unclipped, pays its square.
    """

    env_id: str = setting("CartPole-v1", code=lambda env_id: ":" in env_id)  # "module:Env-v0" imports module
    env_kwargs: list = setting([], item=str)  # "key=value" strings, values read as TOML
    episodes: int = setting(1, 1, 10_000)  # per individual and generation; fitness is their mean return
    max_episode_steps: int = setting(0, 0, MAX_STEPS)  # 0: the spec's
    # the policy: the paper's "mlp", a recurrent one, ARS's "linear" or the user's nn.Module ("module")
    policy: str = setting("mlp", choices=POLICIES)
    # hidden units (recurrent units) of "mlp", "elman", "fully_recurrent"; unused by "linear", "module"
    hidden: int = setting(16, 0, MAX_HIDDEN)
    module: str = setting("", code=bool)  # "package.module:function", with policy = "module"
    # what selection sees: each return minus the population's worst ("shift") or rank / (P - 1)
    fitness_transform: str = setting("shift", choices=TRANSFORMS)
    # standardize observations by their running mean and variance, frozen for a generation
    normalize_observations: bool = setting(False)
    # subtracted from every training step's reward (not the test episodes'): ARS's survival-bonus shift
    reward_shift: float = setting(0.0, -1e6, 1e6)
    success_return: float = setting(None, optional=True)  # None: the spec's reward_threshold
    # episodes each generation's champion plays on fixed starts: its test return picks best.pt
    test_episodes: int = setting(10, 1, 10_000)
    # the reset seed of the test episodes, the same every generation
    test_seed: int = setting(1000, 0, 2**63 - 1)

    genome = "real"
    has_success_test = True
    dtype, torch_dtype = "float32", torch.float32  # the policies run in float32

    def __post_init__(self):
        check_settings(self)
        self.kwargs = parse_env_kwargs(self.env_kwargs)
        probe = make_vector_env(self.env_id, 1, self.kwargs)  # checks the id, kwargs and spaces
        spec = gymnasium.spec(self.env_id)
        self.max_episode_steps = self.max_episode_steps or spec.max_episode_steps or 0
        if self.max_episode_steps < 1:
            raise SettingError("max_episode_steps", f"must be set: {self.env_id} has no limit of its own")
        if self.success_return is None and spec.reward_threshold is not None:
            self.success_return = float(spec.reward_threshold)
        self.n_observations = observation_size(probe.single_observation_space)
        self.n_outputs = ActionMap(probe.single_action_space).n_outputs
        probe.close()
        self.network = self.build_policy()
        self.n_genes = self.network.n_weights
        self.start(0)
        self._envs = {}  # number of copies -> vector env, made once

    def build_policy(self):
        if self.policy == "linear":
            return BatchedLinear(self.n_observations, self.n_outputs)
        if self.policy != "module":
            return build_controller(self.policy, self.n_observations, self.hidden, self.n_outputs)
        path, _, name = self.module.partition(":")
        try:
            factory = getattr(importlib.import_module(path), name)
        except (ImportError, AttributeError, ValueError):
            raise SettingError("module", f"must name a function as 'package.module:function', "
                               f"got {self.module!r}") from None
        try:
            network = factory(self.n_observations, self.n_outputs)
        except Exception as error:  # noqa: BLE001 - the user's code, any failure of it
            raise SettingError("module", f"{self.module!r} raised {type(error).__name__}: {error}") from None
        if not isinstance(network, nn.Module) or not any(p.is_floating_point() for p in network.parameters()):
            raise SettingError("module", f"{self.module!r} must return a torch.nn.Module with floating "
                               f"parameters (the genome), got {type(network).__name__}")
        return ModuleController(network, self.n_observations, self.n_outputs)

    # The run's hooks (neuroevo/run.py): its seed, the checkpointed state, the best's policy state.
    def start(self, seed, state=None, split=False):
        """Begin the run of ``seed``, or continue it from a checkpoint's ``state``; ``split``:
        the processes of a run under torchrun share the champion's test episodes too."""
        self.seed, self.evaluations, self.episodes_played, self.episodes_to_success = seed, 0, 0, -1
        self.split = split
        self.normalizer = ObservationNormalizer(self.n_observations) if self.normalize_observations else None
        self.evaluated_with, self.last_returns, self._champion = self.normalizer, None, (None, None)
        if state is not None:
            counts = ("seed", "evaluations", "episodes_played", "episodes_to_success")
            keys = {*counts, "normalizer"} if self.normalizer is not None else set(counts)
            if not isinstance(state, dict) or set(state) != keys:
                raise ValueError(f"the task state must hold {sorted(keys)}")
            for key in counts:
                value = state[key]
                if isinstance(value, bool) or not isinstance(value, int) or value < (-1 if key == "episodes_to_success" else 0):
                    raise ValueError(f"the task state's {key} is {value!r}, not a count")
            if state["seed"] != seed:
                raise ValueError(f"the task state is of seed {state['seed']}, the run's is {seed}")
            self.evaluations, self.episodes_played = state["evaluations"], state["episodes_played"]
            self.episodes_to_success = state["episodes_to_success"]
            if self.normalizer is not None:
                self.normalizer.load_state_dict(state["normalizer"])

    def state_dict(self):
        state = {"seed": self.seed, "evaluations": self.evaluations,
                 "episodes_played": self.episodes_played, "episodes_to_success": self.episodes_to_success}
        if self.normalizer is not None:
            state["normalizer"] = self.normalizer.state_dict()
        return state

    def policy_state(self):
        """What the last evaluation's policies need besides their genomes to run on their own."""
        return {} if self.evaluated_with is None else {"normalizer": self.evaluated_with.state_dict()}

    def merit(self, genome):
        """The generation's champion's test return, by which the run ranks its best."""
        return self.champion_return(genome)

    def champion_return(self, genome):
        """Mean test return of the generation's champion ``genome``, with the statistics the
        generation was evaluated with; played once a generation. In a split run each process plays its share
        of the test episodes (episode ``e`` reset with ``test_seed + e`` wherever it is played,
        in a sync vector env), and every process gets all of their returns, in episode order."""
        if self._champion[0] == self.evaluations:
            return self._champion[1]
        if not self.split:
            returns = self.test_return(genome, self.policy_state())
        else:
            rank, ranks = distributed.world()
            lo, hi = distributed.shard_bounds(self.test_episodes, ranks, rank)

            def mine():
                return self.test_return(genome, self.policy_state(), hi - lo, self.test_seed + lo) \
                    if hi > lo else np.zeros(0)
            returns = np.concatenate(distributed.gather_results(mine, "playing the test episodes"))
        self._champion = (self.evaluations, float(returns.mean()))
        return self._champion[1]

    def vector_env(self, copies):
        if copies not in self._envs:
            self._envs[copies] = make_vector_env(self.env_id, copies, self.kwargs, self.max_episode_steps)
        return self._envs[copies]

    def play(self, genomes, episodes, seed, normalizer, observe=None, reward_shift=0.0):
        """``(P, episodes)`` returns of ``genomes`` from the reset ``seed``."""
        vec = self.vector_env(len(genomes) * episodes)
        return episode_returns(vec, self.network, genomes, episodes, seed,
                               self.max_episode_steps, normalizer, observe, reward_shift)

    def memory_estimate(self, batch, gradient=False):
        """Estimated peak bytes of a generation of ``batch`` policies: its vector env of
        ``batch x episodes`` copies and the test episodes' (``COPY_BYTES`` a copy), and the
        policies' parameters."""
        native = gymnasium.spec(self.env_id).vector_entry_point is not None
        copies = batch * self.episodes + self.test_episodes
        return copies * COPY_BYTES[native] + 8 * 4 * batch * self.n_genes

    @property
    def record_width(self):
        """A row's record: its mean return, then with normalization its observations' count,
        mean and sum of squared deviations (`ObservationMoments`)."""
        return 1 + (1 + 2 * self.n_observations if self.normalizer is not None else 0)

    def records(self, population):
        """The generation's episodes of ``population``: a row's record depends on its policy,
        the generation and the frozen statistics alone (the reset seeds of a sync vector env
        do not depend on the row; see the module docstring for a native one)."""
        moments = None if self.normalizer is None else ObservationMoments(len(population) * self.episodes,
                                                                            self.n_observations)
        returns = self.play(population, self.episodes, generation_seed(self.seed, self.evaluations),
                            self.normalizer, moments, self.reward_shift)
        columns = [returns.mean(1, keepdims=True)]
        if moments is not None:
            columns.append(moments.per_individual(self.episodes))
        return torch.from_numpy(np.concatenate(columns, 1))

    def conclude(self, records):
        """The fitness transform of the mean returns; the statistics take in the generation's
        observations after it, so every individual of it saw the same ones."""
        records = records.numpy()
        self.evaluated_with = None if self.normalizer is None else self.normalizer.copy()
        if self.normalizer is not None:
            count, mean, m2 = pooled_moments(*np.split(records[:, 1:], [1, 1 + self.n_observations], 1))
            self.normalizer.update(int(count[0]), mean, m2)
        self.evaluations += 1
        self.episodes_played += len(records) * self.episodes
        self.last_returns = records[:, 0]
        return returns_to_fitness(self.last_returns, self.fitness_transform)

    def normalizer_of(self, policy_state):
        """The observation normalizer a saved ``policy_state`` holds, None without one."""
        if not policy_state or "normalizer" not in policy_state:
            return None
        normalizer = ObservationNormalizer(self.n_observations)
        normalizer.load_state_dict(policy_state["normalizer"])
        return normalizer

    def test_return(self, genome, policy_state=None, episodes=None, seed=None):
        """Mean return of ``genome`` over ``episodes`` (default ``test_episodes``) episodes reset
        with ``seed`` (default ``test_seed``), with the normalizer of ``policy_state``."""
        returns = self.play(genome.unsqueeze(0), episodes or self.test_episodes,
                            self.test_seed if seed is None else seed, self.normalizer_of(policy_state))
        return returns[0]

    def solved(self, genome, best_fitness):
        """The generation's champion reaches ``success_return`` over the test episodes."""
        if self.success_return is None or self.champion_return(genome) < self.success_return:
            return False
        self.episodes_to_success = self.episodes_played
        return True

    def metrics(self, genome):
        returns = self.last_returns
        return {"return_best": float(returns.max()), "return_mean": float(returns.mean()),
                "return_min": float(returns.min()), "return_test": self.champion_return(genome)}

    def figures(self, genome, history):
        generations = [h["generation"] for h in history]
        lines = [(name, [h[f"return_{name}"] for h in history], "-") for name in ("best", "mean", "min")]
        lines.append(("champion's test", [h["return_test"] for h in history], "k--"))
        if self.success_return is not None:
            lines.append(("success", [self.success_return] * len(history), ":"))
        return {"returns": panels(generations, [("episode return", lines)], xlabel="generation",
                                  title=f"{self.env_id}: training and test returns")}

    def summary(self, genome, policy_state=None):
        summary = {"test_return": float(self.test_return(genome, policy_state).mean()),
                   "test_episodes": self.test_episodes, "test_seed": self.test_seed}
        if self.success_return is not None:
            summary["success_return"] = self.success_return
            summary["episodes_to_success"] = self.episodes_to_success if self.episodes_to_success >= 0 else None
        return summary
