"""Cart-pole balancing, the paper's section 4.2: one pole (eqs. 10-11) or two (Wieland's form,
docs/design.md section 2.3), and the literature's standard double pole (Markov and non-Markov;
recipes/double_pole_standard*.toml)."""
import math
from dataclasses import dataclass

import torch

from neuroevo.rollouts import engine
from neuroevo.rollouts.engine import RENAMED_ROLLOUTS, ROLLOUTS
from neuroevo.recurrent import CONTROLLERS, build_controller
from neuroevo.tasks.generalization import N_STATES, generalization_score
from neuroevo.tasks.protocol import Task
from neuroevo.plots import panels
from neuroevo.recipe import DTYPES, MAX_HIDDEN, MAX_STEPS, SettingError, check_settings, setting
from neuroevo.rollouts.eager import ControllerPolicy, balance_steps, simulate
from plants import DoublePole, SinglePole
from plants._base import INTEGRATORS


@dataclass
class CartPoleTask(Task):
    """Balance ``poles`` poles on a cart with the paper's neurocontroller.

    The network sees the plant's state (4 inputs for one pole, 6 for two) plus a bias, has
    ``hidden`` bipolar-sigmoid units plus a bias, and one output scaled to
    ``+-force_scale`` N. The fitness is "the simulated time until failure", in steps of
    ``dt`` from the paper's initial state (all zero but the first pole's angle), at most
    ``max_steps``; the task is solved when some controller balances all ``max_steps``
    (the paper's test: 100,000 steps).

    The standard double-pole benchmark's settings (Wieland 1991; Gruau, Whitley and Pyeatt
    1996; Stanley and Miikkulainen 2002), all off by default: ``cart_friction`` and
    ``pole_friction`` (the plant's mu_c, mu_p) and ``substeps`` (integration steps per network
    action); ``observation = "positions"``, the non-Markov variant, where the network sees only
    the cart position and the pole angles (no velocities); and ``fitness_kind = "damping"``,
    Gruau et al.'s fitness for it over ``eval_steps`` = 1,000 steps, f = 0.1 f1 + 0.9 f2 with
    f1 = t / eval_steps (t the steps balanced) and f2 = 0.75 / sum over the last 100 balanced
    states of (|x| + |x_d| + |th1| + |th1_d|), 0 when t < 100. With the damping fitness the
    task is solved, as in the literature, when a generation's champion (its fittest, the
    first of equals) also balances ``max_steps`` steps from the start state and then 1,000
    steps from at least ``generalization_threshold`` of the 625 states of
    `neuroevo.tasks.generalization` (`champion_test`).

    ``hidden = 0`` is the literature's network without a hidden layer (the inputs and a bias
    feed the output); ``bias = false`` leaves out the bias nodes and their genes (the linear
    controllers of the literature's Markov benchmark: the cart-pole is symmetric, u(-s) =
    -u(s), and a bias only pushes the cart one way). ``controller`` = ``"elman"`` or
    ``"fully_recurrent"`` makes the network a recurrent one of `neuroevo.recurrent` with
    ``hidden`` (>= 1) recurrent units, its memory reset at the start of every rollout; with
    ``observation = "positions"`` it is the literature's non-Markov double pole with memory.
    ``robust_starts`` > 0 makes the success test robust: a controller that
    passes it must also balance ``max_steps`` from each of ``robust_starts`` start states whose
    first pole angle is moved by at most ``robust_perturbation`` rad (`robust_offsets`), so a
    success that rests on the rounding of one trajectory does not count.
    """

    poles: int = setting(1, choices=(1, 2))
    max_steps: int = setting(100_000, 1, MAX_STEPS)
    # rad, of the first pole: 0.1 rad single, 2.5 degrees double; inside the failure angle
    initial_angle: float = setting(0.1)
    angle_limit_deg: float = setting(15.0, 0, 90, lo_open=True, unit="degrees")
    track_limit: float = setting(2.4, 0, 1000, lo_open=True, unit="m")
    hidden: int = setting(10, 0, MAX_HIDDEN)  # 0: no hidden layer, the literature's small network
    bias: bool = setting(True)  # the network's bias nodes (the paper's); false: none, nor their genes
    # the network: the paper's feed-forward one, or a recurrent one (neuroevo.recurrent)
    controller: str = setting("mlp", choices=tuple(CONTROLLERS))
    force_scale: float = setting(10.0, 0, 1e6, lo_open=True, unit="N")
    dt: float = setting(0.01, 0, 1, lo_open=True, unit="s")
    integrator: str = setting("euler", choices=tuple(INTEGRATORS))
    dtype: str = setting("float32", choices=DTYPES)
    figure_steps: int = setting(1000, 1, MAX_STEPS)  # length of the plotted trajectory of the best controller
    # "compiled" (neuroevo.rollouts.engine; eager where compiling is off or fails) or
    # "eager" (neuroevo.rollouts.eager, the reference)
    rollout: str = setting("compiled", choices=ROLLOUTS, renamed=RENAMED_ROLLOUTS)
    cart_friction: float = setting(0.0, 0, 1000, unit="N")  # the double pole's mu_c
    pole_friction: float = setting(0.0, 0, 1000, unit="N m s")  # the double pole's mu_p
    substeps: int = setting(1, 1, 1000)  # integration steps of dt per network action (double pole)
    observation: str = setting("state", choices=("state", "positions"))  # Markov, or no velocities
    # what each observed input is divided by before the network sees it (None: 1), as the
    # literature's networks see x / 4.8, x_dot / 2, theta / 0.52, theta_dot / 2 (NEAT's evalNet)
    input_scale: list = setting(None, optional=True)
    fitness_kind: str = setting("steps", choices=("steps", "damping"))  # the paper's, or Gruau et al.'s
    eval_steps: int = setting(1000, 100, MAX_STEPS)  # the damping fitness's rollout, in network actions
    # the damping task's success: states of 625 balanced
    generalization_threshold: int = setting(200, 0, N_STATES)
    robust_starts: int = setting(0, 0, 100)  # perturbed start states the successful champion must also balance
    # rad: the largest move of the first pole's start angle in the robust test
    robust_perturbation: float = setting(1e-6, 0, 1e-3, lo_open=True, unit="rad")

    genome = "real"
    has_success_test = True

    def __post_init__(self):
        check_settings(self)
        limit = math.radians(self.angle_limit_deg)
        if not abs(self.initial_angle) < limit:  # a pole that starts failed scores 0 for everyone
            raise SettingError("initial_angle", f"must lie strictly inside the failure angle, "
                               f"|initial_angle| < {limit:.6g} rad (task.angle_limit_deg = "
                               f"{self.angle_limit_deg:g}), got {self.initial_angle!r}")
        for key, off in (("cart_friction", 0.0), ("pole_friction", 0.0), ("substeps", 1)):
            if self.poles == 1 and getattr(self, key) != off:
                raise SettingError(key, f"applies to the double pole (poles = 2), got {getattr(self, key)!r}")
        standard = dict(mu_c=self.cart_friction, mu_p=self.pole_friction, substeps=self.substeps)
        plant_cls, extra = (SinglePole, {}) if self.poles == 1 else (DoublePole, standard)
        self.plant = plant_cls(angle_limit=math.radians(self.angle_limit_deg),
                               track_limit=self.track_limit, dt=self.dt, integrator=self.integrator,
                               **extra)
        self.network = build_controller(self.controller, self.plant.n_state, self.hidden, 1,
                                        output_scale=self.force_scale)
        # the observed state entries: all, or the cart position and the pole angles
        self.inputs = tuple(range(self.plant.n_state)) if self.observation == "state" else \
            (0,) + self.plant.angle_indices
        self.torch_dtype = getattr(torch, self.dtype)
        if self.input_scale is not None and (len(self.input_scale) != len(self.inputs) or
                                             not all(0 < v < math.inf for v in self.input_scale)):
            raise SettingError("input_scale", f"must be {len(self.inputs)} finite numbers > 0, one per "
                               f"observed input, got {self.input_scale!r}")
        self.gene_index, self.gene_divisor = self._genes()
        self.n_genes = len(self.gene_index)
        self._champion_results = {}  # genome bytes -> champion_test's, ("robust", bytes) -> the robust test's

    def _genes(self):
        """Where each gene sits in ``self.network``'s weights (which see the whole state, with
        bias nodes) and what it is divided by there: the weights of the observed inputs (by
        their ``input_scale``) and, with ``bias``, of the bias nodes; every other weight is 0.
        The inputs' weights are the first block of every controller's genome
        (`neuroevo.recurrent`'s layout)."""
        width = self.hidden or 1  # the columns of the matrix the inputs feed (no hidden layer: the output's)
        held = torch.ones(self.network.n_weights, dtype=torch.bool)
        divisor = torch.ones(self.network.n_weights, dtype=torch.float64)
        for row in range(self.plant.n_state):  # the input rows of the first matrix
            columns = slice(row * width, (row + 1) * width)
            held[columns] = row in self.inputs
            if self.input_scale is not None and row in self.inputs:
                divisor[columns] = self.input_scale[self.inputs.index(row)]
        held[self.network.bias_mask()] = self.bias
        index = held.nonzero().squeeze(1)
        return index, divisor[index]

    def full_weights(self, genomes):
        """(P, n_genes) genomes as weights of ``self.network`` (`_genes`): the unobserved
        inputs and the left-out bias nodes get weight 0, so its outputs are those of the
        smaller network, and an input's weights are divided by its ``input_scale``, so the
        network sees x / scale."""
        if self.n_genes == self.network.n_weights and self.input_scale is None:
            return genomes
        weights = genomes.new_zeros(len(genomes), self.network.n_weights)
        weights[:, self.gene_index.to(genomes.device)] = genomes / self.gene_divisor.to(genomes)
        return weights

    def initial_state(self, size):
        state = torch.zeros(size, self.plant.n_state, dtype=self.torch_dtype)
        state[:, 2] = self.initial_angle
        return state

    def policy(self, genomes):
        """The controllers of ``genomes`` as one policy, state -> force (`ControllerPolicy`)."""
        return ControllerPolicy(self.network, self.full_weights(genomes), lambda y: y.squeeze(-1))

    def balance(self, population, state0, n_steps):
        """Steps each controller balances from its start state, at most ``n_steps``."""
        if self.rollout == "compiled":  # neuroevo.rollouts.engine: faster, equal to round-off (see there)
            return engine.balance_steps_compiled(self.plant, self.network, self.full_weights(population),
                                                 state0, n_steps)
        return balance_steps(self.plant, self.policy(population), state0, n_steps)

    def memory_estimate(self, batch, gradient=False):
        """Estimated peak bytes of a generation's rollouts of ``batch`` controllers and the
        champion's tests: a few rows of states, inputs and activations a controller (a rollout
        keeps no trajectory), for the batch, the generalization test's start states and the
        robust starts, and the figure's trajectory of ``figure_steps`` states (``gradient``:
        the rollouts are not differentiated)."""
        row = 8 * (self.n_genes + 16 * (self.hidden + 8))
        return row * (batch + N_STATES + self.robust_starts) + 8 * 16 * self.figure_steps

    def fitness(self, population):
        state0 = self.initial_state(len(population))
        if self.fitness_kind == "damping":
            return damping_fitness(self.plant, self.policy(population), state0, self.eval_steps)
        return self.balance(population, state0, self.max_steps).to(torch.float64)

    def solved(self, genome, best_fitness):
        """The paper's test: the best balances ``max_steps``. With the damping fitness, the
        literature's: the generation's champion ``genome`` passes `champion_test`. With
        ``robust_starts``, the champion must also pass `passes_robust_test`."""
        if self.fitness_kind == "steps":
            passed = best_fitness >= self.max_steps
            # that fitness is the steps balanced from the start state: `summary`'s figure
            self._champion_results.setdefault(_key(genome), {"champion_steps": int(best_fitness)})
        else:
            result = self.champion_test(genome)
            passed = result["champion_steps"] >= self.max_steps and \
                result.get("champion_generalization", 0) >= self.generalization_threshold
        return passed and self.passes_robust_test(genome)

    def robust_offsets(self):
        """The moves of the first pole's start angle for the robust test: +-delta / m, +-2
        delta / m, ..., up to +-delta (delta = ``robust_perturbation``, m = ceil(n / 2)),
        ``robust_starts`` of them, never 0."""
        n, half = self.robust_starts, -(-self.robust_starts // 2)
        return [(-1) ** i * self.robust_perturbation * (i // 2 + 1) / half for i in range(n)]

    def passes_robust_test(self, genome):
        """Whether ``genome`` balances ``max_steps`` from every start of `robust_offsets` (True
        when ``robust_starts`` is 0), in one batch; remembered by genome."""
        if self.robust_starts == 0:
            return True
        key = ("robust", _key(genome))
        if key not in self._champion_results:
            state0 = self.initial_state(self.robust_starts)
            state0[:, 2] += torch.tensor(self.robust_offsets(), dtype=state0.dtype)
            genomes = genome.unsqueeze(0).repeat(self.robust_starts, 1)
            steps = self.balance(genomes, state0, self.max_steps)
            self._champion_results[key] = bool((steps >= self.max_steps).all())
        return self._champion_results[key]

    def champion_test(self, genome):
        """The literature's test of a damping-fitness champion: the steps it balances from the
        start state, at most ``max_steps``, and if it balances them all (and the threshold is
        not 0), its generalization score. Remembered by genome, so a surviving elite is not
        tested again."""
        key = _key(genome)
        if key not in self._champion_results:
            steps = self._start_steps(genome)
            result = {"champion_steps": steps}
            if steps >= self.max_steps and self.generalization_threshold > 0:
                result["champion_generalization"] = generalization_score(self, genome)
            self._champion_results[key] = result
        return dict(self._champion_results[key])

    def metrics(self, genome):
        """With the damping fitness, the generation's champion's `champion_test`."""
        return {} if self.fitness_kind == "steps" else self.champion_test(genome)

    def figures(self, genome, history):
        with torch.no_grad():
            states = simulate(self.plant, self.policy(genome.unsqueeze(0)), self.initial_state(1),
                              self.figure_steps)[:, 0]
        t = torch.arange(len(states)) * self.dt * self.substeps
        angles = [("theta" if self.poles == 1 else f"theta{i + 1}", states[:, 2 + 2 * i])
                  for i in range(self.poles)]
        rows = [("x (m)", [("cart", states[:, 0], "-")]),
                ("angle (deg)", [(name, torch.rad2deg(a), "-") for name, a in angles])]
        title = f"{'single' if self.poles == 1 else 'double'} pole, best controller (paper Fig. {5 + self.poles})"
        return {"trajectory": panels(t, rows, xlabel="t (s)", title=title)}

    def summary(self, genome):
        """The steps ``genome`` balances from the start state: known from the run where the
        success test or `champion_test` has seen it (a 100,000-step rollout saved), else run."""
        known = self._champion_results.get(_key(genome))
        return {"balance_steps": self._start_steps(genome) if known is None else known["champion_steps"]}

    def _start_steps(self, genome):
        """The steps ``genome`` balances from the start state, at most ``max_steps``."""
        return int(self.balance(genome.unsqueeze(0), self.initial_state(1), self.max_steps)[0])


def _key(genome):
    """A genome's bytes: the key of `CartPoleTask`'s remembered results."""
    return genome.detach().cpu().numpy().tobytes()


def damping_fitness(plant, policy, state0, n_steps):
    """Gruau, Whitley and Pyeatt's (1996) fitness for the non-Markov double pole, (P,) float64:
    f = 0.1 t / n_steps + 0.9 f2, t the steps balanced (at most n_steps), f2 = 0.75 / the sum of
    |x| + |x_d| + |th1| + |th1_d| over the last 100 states before failure (the states after
    actions t - 99 .. t; NEAT's `CartPole::evalNet` sums the same 100), and f2 = 0 for t < 100."""
    rows = []  # after each action: |x| + |x_d| + |th1| + |th1_d|, (P,)
    steps = balance_steps(plant, policy, state0, n_steps,
                          record=lambda state: rows.append(state[:, :4].abs().sum(-1)))
    jiggle = torch.zeros(n_steps, len(state0), dtype=torch.float64, device=state0.device)
    if rows:  # the loop stops early once every individual has failed
        jiggle[:len(rows)] = torch.stack(rows)
    last = torch.arange(100, device=state0.device).unsqueeze(1) + (steps - 100).clamp(min=0)  # (100, P) step indices
    total = jiggle.gather(0, last).sum(0)
    f2 = torch.where(steps >= 100, 0.75 / total.clamp(min=1e-300), 0.0)
    return 0.1 * steps.double() / n_steps + 0.9 * f2
