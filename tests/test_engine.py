"""neuroevo.rollouts.engine: the compiled rollouts against the plain eager path.

Compiling a kernel takes seconds with a warm torch cache and tens of seconds without one, so
the compiled path is checked on small kernels (3 hidden units, 2 steps an iteration, 1 where
the test is not about the iteration's end) and few of them: the single pole in float32
(agreement, compaction, early exit: its static and its dynamic-size compile), the double pole
in float64, the two-link arm in float32, and a plant that only this file defines. The suite
runs with NEUROEVO_COMPILE=0 (tests/conftest.py), so these tests ask for the compiler with
`compile=True`.
"""
import math
import os
import types
import warnings

import pytest
import torch

from neuroevo import cli
from neuroevo.recipe import RECIPES
from neuroevo.rollouts import engine, packaged
from neuroevo.benchmarks import rollouts, timing
from neuroevo.docs_tools import results
from neuroevo.controllers import BatchedMLP, inlined_exp
from neuroevo.rollouts.engine import RolloutStats, balance_steps_compiled, tracking_error_compiled
from neuroevo.rollouts.eager import balance_steps, quintic_path, tracking_error
from plant_checks import stabilizer
from plants import CartPole, DoublePole, OneLinkArm, SinglePole, TwoLinkArm

CART_POLES = {"single": SinglePole, "double": DoublePole}
ARMS = {"one": OneLinkArm, "two": TwoLinkArm}
MAX_STEPS = 1499  # odd: the last compiled call runs one of its two steps
SMALL = dict(steps_per_call=2, compile=True)  # with 3 hidden units: kernels that compile quickly


def reference(plant, network, genomes, state0, max_steps):
    """`balance_steps`, and the states it holds (each individual's last before failure)."""
    steps = balance_steps(plant, lambda s: network(genomes, s).squeeze(-1), state0, max_steps)
    state, alive = state0, ~plant.failed(state0)
    for _ in range(int(steps.max())):
        nxt = plant.step(state, network(genomes, state).squeeze(-1))
        alive = alive & ~plant.failed(nxt)
        state = torch.where(alive.unsqueeze(-1), nxt, state)
    return steps, state


def population(kind, dtype, size=64, seed=0, hidden=3):
    """Moderate random controllers from random start states, failing from step 0 to past
    MAX_STEPS, plus a NaN-producing genome, an already failed start and (single pole) a
    controller that balances the whole horizon.

    The weights are uniform in [-1, 1], not the paper's [-10, 10]: such high-gain random
    controllers make the closed loop chaotic, and there a 1-ulp difference between the
    compiled and the eager sin or exp can move a failure by a few steps (`neuroevo.rollouts.engine`)."""
    plant = CART_POLES[kind]()
    network = BatchedMLP(plant.n_state, hidden, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(seed)
    genomes = torch.rand(size, network.n_weights, generator=generator, dtype=dtype) * 2 - 1
    state0 = (torch.rand(size, plant.n_state, generator=generator, dtype=dtype) - 0.5) * 0.2
    genomes[3, 7] = math.nan  # a NaN force: fails at the first step
    state0[4, 2] = 0.5  # beyond 15 degrees: failed from the start
    if kind == "single":
        genomes[5] = stabilizer(network.n_hidden, dtype)
        state0[5] = torch.tensor([0.0, 0.0, 0.1, 0.0], dtype=dtype)
    return plant, network, genomes, state0


def tolerance(dtype):
    return dict(rtol=1e-4, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-12)


@pytest.mark.slow  # compiles
@pytest.mark.parametrize("kind, dtype, shrink, steps_per_call", [("single", torch.float32, 0.5, 2),
                                                                 ("double", torch.float64, 0.0, 1)])
def test_compiled_rollout_equals_the_eager_reference(kind, dtype, shrink, steps_per_call):
    """With compaction (the static kernel, then the dynamic-size one) and without; the single
    pole's kernel also ends a rollout inside a two-step iteration (MAX_STEPS is odd)."""
    plant, network, genomes, state0 = population(kind, dtype)
    ref_steps, ref_state = reference(plant, network, genomes, state0, MAX_STEPS)
    stats = RolloutStats()
    steps, state = balance_steps_compiled(plant, network, genomes, state0, MAX_STEPS, shrink=shrink,
                                          return_state=True, stats=stats, compile=True,
                                          steps_per_call=steps_per_call)
    assert stats.compiled and bool(stats.batch_sizes) == (shrink > 0)
    assert steps.dtype == torch.long and torch.equal(steps, ref_steps)
    assert steps[3] == 0 and steps[4] == 0
    assert len(set(steps.tolist())) > 15  # failure times spread out
    if kind == "single":
        assert steps[5] == MAX_STEPS
    torch.testing.assert_close(state, ref_state, **tolerance(dtype))


@pytest.mark.slow  # compiles
def test_a_row_does_not_depend_on_the_rest_of_its_batch():
    """What seed studies rely on (neuroevo.study.run_together): a population evaluated alone
    or stacked with others (a whole batch's static kernel, a compacted batch's dynamic one)
    gets the same steps and states, to the bit, for the paper's high-gain random weights."""
    plant = SinglePole()
    network = BatchedMLP(4, 3, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(1)
    genomes = torch.rand(64, network.n_weights, generator=generator) * 20 - 10
    state0 = (torch.rand(64, 4, generator=generator) - 0.5) * 0.2
    # compacted as a batch of 512 rows or more would be: the kernels of the agreement test above
    together = balance_steps_compiled(plant, network, genomes, state0, MAX_STEPS, return_state=True,
                                      shrink=0.5, **SMALL)
    for rows in (slice(0, 32), slice(32, 64)):  # each padded to the 64 rows compiled
        alone = balance_steps_compiled(plant, network, genomes[rows], state0[rows], MAX_STEPS,
                                       return_state=True, shrink=0.5, **SMALL)
        assert torch.equal(alone[0], together[0][rows])
        assert torch.equal(alone[1], together[1][rows])


@pytest.mark.slow  # compiles
def test_the_loop_exits_early_once_everyone_has_failed():
    """The paper's random controllers all fail within a few hundred steps: the compiled loop
    stops at the end of the iteration of the last failure, not at max_steps."""
    plant = SinglePole()
    network = BatchedMLP(4, 3, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(0)
    genomes = torch.rand(64, network.n_weights, generator=generator) * 20 - 10
    state0 = torch.tensor([0.0, 0.0, 0.1, 0.0]).repeat(64, 1)
    stats = RolloutStats()
    steps = balance_steps_compiled(plant, network, genomes, state0, 100_000, check_every=50,
                                   stats=stats, **SMALL)
    last = int(steps.max())  # the last failure is at step last + 1
    assert stats.compiled and last < 1000
    assert stats.steps == -(-(last + 1) // 2) * 2  # the end of that loop iteration (2 steps)
    assert stats.calls == 1  # no compaction for 64 rows: one call, which stops by itself


class PointMassPole(CartPole):
    """A plant the compiled rollout has never seen, defined here with only `_derivative` and the state
    metadata: an inverted pendulum with its mass m at the tip of a massless rod of length l on a
    cart of mass M (the Euler-Lagrange equations of the positions (x, 0) and
    (x + l sin th, l cos th))."""

    n_state, n_inputs, angle_indices = 4, 1, (2,)
    state_names = ("x", "x_dot", "theta", "theta_dot")
    M, m, l, g = 1.0, 0.1, 0.5, 9.8  # noqa: E741

    def _derivative(self, state, u):
        _, x_dot, theta, theta_dot = state.unbind(-1)
        sin, cos = torch.sin(theta), torch.cos(theta)
        x_dd = (u + self.m * sin * (self.l * theta_dot**2 - self.g * cos)) / (self.M + self.m * sin**2)
        theta_dd = (self.g * sin - x_dd * cos) / self.l
        return torch.stack((x_dot, x_dd, theta_dot, theta_dd), -1)


@pytest.mark.slow  # compiles
def test_a_plant_defined_outside_the_package_gets_the_compiled_path():
    """With RK4, the integrator that evaluates the user's `_derivative` four times a step (the
    compiled Euler step is the paper plants', above)."""
    plant = PointMassPole(integrator="rk4")
    network = BatchedMLP(4, 3, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(4)
    genomes = torch.rand(48, network.n_weights, generator=generator, dtype=torch.float64) * 2 - 1
    state0 = (torch.rand(48, 4, generator=generator, dtype=torch.float64) - 0.5) * 0.2
    ref_steps, ref_state = reference(plant, network, genomes, state0, MAX_STEPS)
    stats = RolloutStats()
    steps, state = balance_steps_compiled(plant, network, genomes, state0, MAX_STEPS, compile=True,
                                          steps_per_call=1, return_state=True, stats=stats)
    assert stats.compiled and torch.equal(steps, ref_steps)
    assert len(set(steps.tolist())) > 10
    torch.testing.assert_close(state, ref_state, **tolerance(torch.float64))


def test_a_population_dead_at_the_start_runs_no_step():
    plant = SinglePole()
    network, genomes, state0 = rollouts.population(plant, 20, angle=0.3)
    stats = RolloutStats()
    steps = balance_steps_compiled(plant, network, genomes, state0, 1000, stats=stats)
    assert steps.tolist() == [0] * 20
    assert stats.steps == 0 and stats.calls == 0


def arm_population(kind, dtype, size=40, hidden=3):
    plant = ARMS[kind]()
    joints = plant.n_state // 2
    network = BatchedMLP(2 * joints, hidden, joints)
    generator = torch.Generator().manual_seed(1)
    genomes = torch.rand(size, network.n_weights, generator=generator, dtype=dtype) * 2 - 1
    genomes[2, 0] = math.nan  # a diverging individual: +inf
    n_steps = 301
    q_d, qd_d = quintic_path(torch.arange(n_steps + 1, dtype=dtype) * plant.dt)
    q_d, qd_d = q_d[:, :joints], qd_d[:, :joints]
    state0 = torch.cat((q_d[0], qd_d[0])).repeat(size, 1)
    scale = [120.0, 40.0][:joints]
    return plant, network, genomes, q_d[:-1], qd_d[:-1], state0, n_steps, scale


def arm_reference(plant, network, genomes, q_d, qd_d, state0, n_steps, scale):
    scale_t = torch.tensor(scale, dtype=genomes.dtype)

    def policy(errors):
        torques = network(genomes, errors) * scale_t
        return torques.squeeze(-1) if len(scale) == 1 else torques

    return tracking_error(plant, policy, q_d, qd_d, state0, n_steps)


@pytest.mark.parametrize("kind", ARMS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_with_compilation_disabled_the_arm_path_is_tracking_error(kind, dtype, monkeypatch):
    monkeypatch.setenv(engine.COMPILE_ENV, "0")
    args = arm_population(kind, dtype)
    stats = RolloutStats()
    error = tracking_error_compiled(*args[:-1], torque_scale=args[-1], stats=stats)
    assert not stats.compiled and torch.equal(error, arm_reference(*args))


@pytest.mark.parametrize("hidden", [10, 0])
def test_network_as_explicit_sums_equals_batched_mlp(hidden):
    for outputs in (1, 2):
        network = BatchedMLP(6, hidden, outputs, output_scale=10.0, bias=0.5)
        genomes = torch.rand(300, network.n_weights, dtype=torch.float64) * 20 - 10
        x = torch.randn(300, 6, dtype=torch.float64)
        u, memory = network.kernel_forward(network.kernel_layout(genomes), (), x)
        assert memory == ()
        torch.testing.assert_close(u, network(genomes, x), rtol=1e-12, atol=1e-12)


def test_float64_kernels_are_built_for_avx2_only_where_torch_runs_avx512():
    assert engine.float64_simdlen(torch.float64, "AVX512") == 256
    assert engine.float64_simdlen(torch.float32, "AVX512") is None
    for capability in ("AVX2", "DEFAULT", "SVE256", "NO AVX"):
        assert engine.float64_simdlen(torch.float64, capability) is None


@pytest.mark.slow  # compiles
@pytest.mark.skipif(engine.float64_simdlen(torch.float64) is None, reason="needs AVX-512")
def test_compiled_float64_sin_cos_and_exp_are_the_same_bits_on_avx2_and_avx512():
    """What lets the compiled rollout build its float64 kernels for AVX2 (`engine.float64_simdlen`)
    without changing a result: angles and the network's activations, zero, NaN and huge."""
    generator = torch.Generator().manual_seed(0)
    x = torch.cat(((torch.rand(500_000, generator=generator, dtype=torch.float64) * 2 - 1) * 4,
                   torch.randn(100_000, generator=generator, dtype=torch.float64) * 1e-3,
                   torch.tensor([0.0, -0.0, 1e300, -1e300, math.nan], dtype=torch.float64)))
    a = (torch.rand(len(x), generator=generator, dtype=torch.float64) * 2 - 1) * 60

    def functions(x, a):
        return torch.sin(x), torch.cos(x), 2.0 / (1.0 + torch.exp(a)) - 1.0

    avx2, avx512 = (torch.compile(functions, dynamic=False, options={"cpp.simdlen": width})(x, a)
                    for width in (256, 512))
    for ours, theirs in zip(avx2, avx512):  # NaN as 7: a value none of the three can take
        assert torch.equal(ours.nan_to_num(7.0), theirs.nan_to_num(7.0))


def test_the_inlined_exp_is_accurate_to_an_ulp_and_keeps_nan():
    x = torch.linspace(-60, 60, 200_001)
    relative = ((inlined_exp(x).double() - x.double().exp()) / x.double().exp()).abs().max()
    assert relative <= 1.0 * torch.finfo(torch.float32).eps  # measured 0.66
    assert torch.isnan(inlined_exp(torch.tensor([math.nan]))).all()
    assert math.isclose(inlined_exp(torch.tensor([1e9]))[0], math.exp(60.0), rel_tol=1e-6)


@pytest.mark.slow  # long eager rollouts
@pytest.mark.parametrize("kind", CART_POLES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_with_compilation_disabled_the_eager_path_runs_and_equals_balance_steps(
        kind, dtype, monkeypatch):
    monkeypatch.setenv(engine.COMPILE_ENV, "0")
    assert not engine.compile_enabled()
    plant, network, genomes, state0 = population(kind, dtype, size=200, seed=2, hidden=10)
    stats = RolloutStats()
    steps, state = balance_steps_compiled(plant, network, genomes, state0, MAX_STEPS,
                                          return_state=True, stats=stats)
    ref_steps, ref_state = reference(plant, network, genomes, state0, MAX_STEPS)
    assert not stats.compiled and stats.calls == stats.steps and stats.batch_sizes
    assert torch.equal(steps, ref_steps)  # the same operations: exactly equal
    torch.testing.assert_close(state, ref_state, rtol=0, atol=0)


def test_a_compiler_failure_is_one_line_and_a_log_and_falls_back_to_eager(monkeypatch, tmp_path):
    def broken(*args, **kwargs):
        def fail(*a, **k):
            raise RuntimeError("no C++ compiler\n" + "compiler output line\n" * 5000)
        return fail

    log = tmp_path / "compile.log"
    monkeypatch.setenv(engine.COMPILE_LOG_ENV, str(log))
    monkeypatch.setattr(engine, "_KERNELS", {})
    monkeypatch.setattr(torch, "compile", broken)
    plant, network, genomes, state0 = population("double", torch.float64, size=40)
    stats = RolloutStats()
    with pytest.warns(RuntimeWarning, match="no C.. compiler") as caught:
        steps = balance_steps_compiled(plant, network, genomes, state0, 300, stats=stats, compile=True)
    message = str(caught[0].message)
    assert "\n" not in message and str(log) in message and len(message) < 400
    assert log.read_text().count("compiler output line") >= 5000  # the whole text, in the log
    assert not stats.compiled
    assert torch.equal(steps, reference(plant, network, genomes, state0, 300)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the failure is remembered: no second try, no warning
        balance_steps_compiled(plant, network, genomes, state0, 300, compile=True)
    args = arm_population("one", torch.float64)
    with pytest.warns(RuntimeWarning, match="no C.. compiler"):
        assert torch.equal(tracking_error_compiled(*args[:-1], torque_scale=args[-1], compile=True),
                           arm_reference(*args))


def test_shrinking_and_check_intervals_change_only_the_work():
    plant, network, genomes, state0 = population("single", torch.float32, size=200, seed=3)
    base = balance_steps_compiled(plant, network, genomes, state0, 700, compile=False, shrink=0)
    for shrink in (0.0, 0.9):
        stats = RolloutStats()
        steps = balance_steps_compiled(plant, network, genomes, state0, 700, compile=False,
                                       shrink=shrink, check_every=7, stats=stats)
        assert torch.equal(steps, base)
        assert bool(stats.batch_sizes) == (shrink > 0)
        assert all(size % engine.ALIGN == 0 for size in stats.batch_sizes)


def test_bad_arguments_raise():
    plant, network, genomes, state0 = population("single", torch.float32, size=8)
    with pytest.raises(ValueError, match="max_steps"):
        balance_steps_compiled(plant, network, genomes, state0, -1)
    with pytest.raises(ValueError, match="4 inputs"):
        balance_steps_compiled(plant, BatchedMLP(6, 10, 1), genomes, state0, 10)
    with pytest.raises(ValueError, match="state0 must have shape"):
        balance_steps_compiled(plant, network, genomes, state0[:4], 10)
    with pytest.raises(ValueError, match="dtype"):
        balance_steps_compiled(plant, network, genomes, state0.double(), 10)
    with pytest.raises(ValueError, match="steps_per_call"):
        balance_steps_compiled(plant, network, genomes, state0, 10, steps_per_call=0)
    args = arm_population("two", torch.float32, size=4)
    with pytest.raises(ValueError, match="torque_scale"):
        tracking_error_compiled(*args[:-1], torque_scale=[1.0, 2.0, 3.0])


@pytest.mark.slow  # imports gymnasium and times every rollout kind
def test_benchmark_runs_on_a_tiny_budget_and_writes_its_keys(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(engine.COMPILE_ENV, "0")  # the benchmark's mechanics, not the compiler
    monkeypatch.setattr(timing, "MIN_REPS", 1)
    monkeypatch.setattr(timing, "MIN_TOTAL_S", 0.0)
    # the profiler's memory records cost 0.5 s a row: tested on its own below
    monkeypatch.setattr(rollouts, "torch_peak_bytes", lambda run: (run(), 2**20)[1])
    monkeypatch.setattr(rollouts, "REFERENCE_BUDGET", 16 * 50)  # the references: 50 of 60 steps
    out = tmp_path / "rollouts.json"
    rollouts.main(["--populations", "16", "--steps", "60", "--gymnasium", "--result", str(out)])
    printed = capsys.readouterr().out
    written = results.load_result(out)
    assert written["source"] == "measured" and written["command"].startswith("neuroevo bench --populations 16")
    assert written["columns"] == rollouts.COLUMNS and len(written["rows"]) == len(written["data"]["ratios"])
    assert any(line.startswith("double_pole.toml generation") for line in written["details"])
    result = written["data"]
    assert {"machine", "steps", "populations", "compiled", "rows", "ratios", "first_call_s",
            "generation", "arms", "notes"} <= set(result)
    methods = {(r["plant"], r["dtype"], r["method"]) for r in result["rows"]}
    assert {(plant, dtype, method) for plant in ("SinglePole", "DoublePole")
            for dtype in ("float32", "float64") for method in ("compiled", "eager")} <= methods
    assert ("UserPole", "float32", "compiled") in methods
    double = next(r for r in result["ratios"] if r["plant"] == "DoublePole" and r["dtype"] == "float64")
    assert double["compiled_over_single_pole"] > 0 and double["compiled_over_float32"] > 0
    for row in result["rows"]:
        assert row["steps_per_s"] > 0 and 1 <= row["peak_mb"] < 2 and row["population"] == 16
        assert row["steps"] == (60 if row["method"] == "compiled" else 50)
        assert row["steps_per_s"] == pytest.approx(16 * row["steps"] / row["seconds"])
    assert {"compiled_s", "eager_s", "best_steps", "mean_steps"} <= set(result["generation"])
    assert result["generation"]["best_steps"] == result["generation"]["best_steps_eager"]
    assert {a["recipe"] for a in result["arms"]} == {"arm1_mga.toml", "arm2_mga.toml"}
    assert not result["compiled"] and "eager fallback" in printed
    assert "SinglePole" in printed and "double_pole.toml generation" in printed
    assert "UserPole" in printed and "bench wall time" in printed
    gym = {r["env"]: r for r in result["gymnasium"]}
    assert set(gym) == {"CartPole-v1", "Acrobot-v1", "Pendulum-v1", "LunarLander-v3"}
    assert all(r["population"] == 16 and r["task_copy_steps_per_s"] > 0 for r in gym.values())
    assert "| Pendulum-v1 | 16 |" in printed


def test_the_benchmarks_peak_memory_counts_what_a_run_holds_at_once():
    """Two 4 MiB tensors alive together, then one 8 MiB after the first is freed: 12 MiB at
    the peak, whatever was allocated before the run."""
    held = torch.ones(2**20)

    def run():
        first, second = torch.ones(2**20), torch.ones(2**20)  # 4 MiB each (float32)
        del first
        third = torch.ones(2**21)
        return second, third
    assert rollouts.torch_peak_bytes(run) == 12 * 2**20
    assert held.sum() == 2**20


@pytest.mark.parametrize("task_name, settings", [("cart_pole", dict(max_steps=300)),
                                                 ("arm", dict(dt=0.01))])
def test_tasks_run_the_rollout_their_setting_and_budget_choose(task_name, settings, monkeypatch):
    """``rollout = "auto"`` (the default) compiles without a budget or with one of at least the
    task's AUTO_COMPILE_FROM evaluations, and runs eagerly below; "compiled" and "eager" hold
    whatever the budget."""
    from neuroevo.tasks import TASKS, arm, cart_pole

    calls = []
    for name in ("balance_steps_compiled", "tracking_error_compiled"):
        real = getattr(engine, name)

        def spy(*args, real=real, **kwargs):
            calls.append(real.__name__)
            return real(*args, compile=False, **kwargs)

        monkeypatch.setattr(engine, name, spy)
    threshold = {"cart_pole": cart_pole, "arm": arm}[task_name].AUTO_COMPILE_FROM
    eager = TASKS[task_name](**settings, rollout="eager")
    genomes = torch.rand(8, eager.n_genes, generator=torch.Generator().manual_seed(0)) * 2 - 1
    expected = eager.fitness(genomes)
    for rollout, budget, compiles in (("auto", None, True), ("auto", threshold, True), ("auto", threshold - 1, False),
                                      ("compiled", 1, True), ("eager", 10**9, False)):
        task = TASKS[task_name](**settings, rollout=rollout)
        if budget is not None:
            task.plan(budget)
        calls.clear()
        assert torch.equal(task.fitness(genomes), expected)  # the compiled path's eager fallback: exact
        assert len(calls) == compiles, (rollout, budget)
    assert not calls and eager.rollout == "eager"
    with pytest.raises(ValueError, match="rollout must be one of 'auto', 'eager', 'compiled', got 'jit'"):
        TASKS[task_name](rollout="jit")


@pytest.mark.slow  # compiles
def test_the_two_link_arms_compiled_tracking_error_equals_the_eager_one_up_to_its_conditioning():
    """recipes/arm2_mga.toml's arm, network and path, one kernel a dtype. On moderate weights
    (uniform in [-1, 1], one diverging NaN individual) the compiled error is the eager one
    within 1e-4 in float32. On the recipe's random population the float32 difference is 1e-1,
    and that is not an error of either: that error integral is so ill-conditioned in float32
    that raising every weight by one ulp moves the eager value by as much (measured 1.0e-1
    against 1.1e-1). In float64 both differences shrink to round-off (measured 1.1e-6 and
    4.7e-6)."""
    from neuroevo.recipe import RECIPES, load_recipe
    from neuroevo.resolve import initial_population, resolve

    def relative(a, b):
        return float(((a - b).abs() / b).max())

    for dtype, largest in (("float32", 0.3), ("float64", 1e-4)):
        recipe = load_recipe(RECIPES / "arm2_mga.toml")
        recipe["task"]["dtype"] = dtype
        setup = resolve(recipe)
        task = setup.task

        def compiled(genomes, stats=None):
            return tracking_error_compiled(
                task.plant, task.network, genomes, task.q_desired[:-1], task.qd_desired[:-1],
                task.initial_state(len(genomes)), task.n_steps, torque_scale=task.torque_scale,
                compile=True, steps_per_call=1, stats=stats or RolloutStats())

        genomes = initial_population(setup, torch.Generator().manual_seed(0))
        eager = task.error_integral(genomes)
        nudged = task.error_integral(torch.nextafter(genomes, torch.full_like(genomes, math.inf)))
        difference, one_ulp = relative(compiled(genomes), eager), relative(nudged, eager)
        assert difference < largest and difference < 3 * one_ulp
        if dtype == "float32":
            assert difference > 1e-3 and one_ulp > 1e-3  # ill-conditioned: far above epsilon
            moderate = torch.rand(genomes.shape, generator=torch.Generator().manual_seed(1)) * 2 - 1
            moderate[2, 0] = math.nan  # a diverging individual: +inf
            stats = RolloutStats()
            error = compiled(moderate, stats)
            assert stats.compiled and stats.calls == 1 and stats.steps == task.n_steps
            assert error[2] == math.inf and torch.isfinite(error[torch.arange(len(error)) != 2]).all()
            torch.testing.assert_close(error, task.error_integral(moderate), rtol=1e-4, atol=0)


def test_a_runs_compile_failure_goes_to_its_folders_compile_log(monkeypatch, tmp_path):
    """`neuroevo run` points the compile log at its run folder (and leaves the environment as
    it was); the run falls back to eager and finishes. Both ways of compiling fail: torch.compile
    and the package's build or load (a package in the cache would otherwise serve the kernel)."""
    def fail(*args, **kwargs):
        raise RuntimeError("no C++ compiler\ncompiler output line")

    monkeypatch.setenv(engine.COMPILE_ENV, "1")
    monkeypatch.delenv(engine.COMPILE_LOG_ENV, raising=False)
    monkeypatch.setattr(engine, "_KERNELS", {})
    monkeypatch.setattr(torch, "compile", lambda *args, **kwargs: fail)
    monkeypatch.setattr(packaged.PackagedKernel, "_load_or_build", fail)
    out = tmp_path / "run"
    with pytest.warns(RuntimeWarning, match="no C.. compiler"):
        assert cli.main(["run", str(RECIPES / "single_pole.toml"), "--out", str(out), "--quiet",
                         "--set", "run.generations=1", "--set", "population.size=4", "--set", "task.rollout=compiled",
                         "--set", "task.max_steps=50", "--set", "run.figures=false"]) == 0
    assert "compiler output line" in (out / "compile.log").read_text()
    assert (out / "summary.json").exists() and engine.COMPILE_LOG_ENV not in os.environ


def test_threaded_kernels_take_only_the_cores_no_other_process_holds(monkeypatch):
    monkeypatch.setattr(engine.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(engine.time, "sleep", lambda seconds: None)
    for others, free in ((0, 4), (1, 3), (2, 2), (3, 1), (8, 1)):
        monkeypatch.setattr(engine, "others_running", lambda: others)
        assert engine.free_cores() == free
    readings = iter([0, 8, 0])  # a moment's burst does not count: the median
    monkeypatch.setattr(engine, "others_running", lambda: next(readings))
    assert engine.free_cores() == 4

    def unreadable():
        raise OSError("no /proc")

    monkeypatch.setattr(engine, "others_running", unreadable)
    assert engine.free_cores() == 4


def test_this_processs_own_running_threads_are_not_counted_as_another_processs_load(monkeypatch, tmp_path):
    """/proc/loadavg counts 5 threads running; 2 of them are this process's (one of its OpenMP
    threads still spinning after a kernel), one of its threads sleeps: 3 are others'."""
    (tmp_path / "loadavg").write_text("1.52 0.98 0.77 5/412 98765\n")
    for thread, state in (("101", "R"), ("102", "S"), ("103", "R")):
        (tmp_path / "self" / "task" / thread).mkdir(parents=True)
        (tmp_path / "self" / "task" / thread / "stat").write_text(f"{thread} (pt main) {state} 1 101 101 0 -1\n")
    monkeypatch.setattr(engine, "PROC", tmp_path)
    assert engine.others_running() == 3
    (tmp_path / "loadavg").write_text("0.10 0.20 0.30 1/412 98765\n")  # a reading taken a moment earlier
    assert engine.others_running() == 0


def test_a_threaded_kernel_runs_each_rollout_on_the_cores_free_then_and_torch_gets_its_threads_back(monkeypatch):
    monkeypatch.setattr(engine.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(engine.time, "sleep", lambda seconds: None)
    before = torch.get_num_threads()
    threaded, one_thread = types.SimpleNamespace(small=False), types.SimpleNamespace(small=True)
    for others, free in ((0, 4), (2, 2), (5, 1)):  # read at each rollout, not once
        monkeypatch.setattr(engine, "others_running", lambda: others)
        with engine.on_free_cores(threaded):
            assert torch.get_num_threads() == free
        assert torch.get_num_threads() == before
        with engine.on_free_cores(one_thread):
            assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), engine.on_free_cores(threaded):
        raise RuntimeError("a failing rollout")
    assert torch.get_num_threads() == before
    options = engine._Kernel(None, engine._Kernel.SMALL, torch.float32, "k", None, 2).options
    assert options["cpp.dynamic_threads"] and options["cpp.threads"] == 4  # the count is the rollout's
    assert "cpp.dynamic_threads" not in engine._Kernel(None, 100, torch.float32, "k", None, 2).options
