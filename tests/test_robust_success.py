"""The robust success test (task.robust_starts): a champion must also balance from start states
whose first pole is moved by at most robust_perturbation, so that a success resting on one
trajectory's rounding does not count."""
from pathlib import Path

import torch

from neuroevo.tasks.cart_pole import CartPoleTask
from plant_checks import stabilizer

DATA = Path(__file__).parent / "data"


def test_the_offsets_reach_the_perturbation_on_both_sides_and_never_zero():
    task = CartPoleTask(robust_starts=4, robust_perturbation=1e-6)
    assert task.robust_offsets() == [5e-7, -5e-7, 1e-6, -1e-6]
    assert CartPoleTask(robust_starts=3, robust_perturbation=2e-6).robust_offsets() == [1e-6, -1e-6, 2e-6]


def test_a_marginal_success_is_refused_and_a_robust_one_kept():
    """An uncontrolled pole (all weights 0, so u = 0) falls at a step that moves with its start
    angle. Just below an angle where the fall comes one step earlier, a budget of exactly the
    steps it balances is 'solved' from the nominal start only."""
    probe = CartPoleTask(poles=1, dtype="float64", max_steps=1000)
    genome = torch.zeros(probe.n_genes, dtype=torch.float64)

    def fall(angle):
        state0 = probe.initial_state(1)
        state0[0, 2] = angle
        return int(probe.balance(genome.unsqueeze(0), state0, 1000)[0])

    lo, hi = 0.05, 0.06  # the fall comes earlier from further out: bisect to where it changes
    assert fall(hi) < fall(lo)
    while hi - lo > 1e-9:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if fall(mid) == fall(lo) else (lo, mid)
    nominal = lo - 2e-7  # 1e-6 further out falls one step earlier; 1e-6 nearer, no earlier
    budget = fall(nominal)
    assert fall(nominal + 1e-6) == budget - 1
    settings = dict(poles=1, dtype="float64", max_steps=budget, initial_angle=nominal)
    assert CartPoleTask(**settings).solved(genome, float(budget))  # the paper's test alone
    assert not CartPoleTask(**settings, robust_starts=2).solved(genome, float(budget))
    robust = CartPoleTask(poles=1, dtype="float64", max_steps=2000, robust_starts=4)
    assert robust.solved(stabilizer(), 2000.0)
    assert not robust.solved(stabilizer(), 1999.0)  # the nominal start must pass first


def test_the_float32_champion_that_passed_by_rounding_luck_is_refused():
    """A real marginal success: the champion with which seed 0 of
    recipes/double_pole_standard.toml (float32, compiled rollout) passed the literature's test,
    balancing all 100,000 actions from the start state (in float32, eager as compiled). Measured,
    not repeated here for their cost: in float64 it balances 27,599 actions from the start
    state, and from the four robust starts of +-0.5e-6 and +-1e-6 rad it falls within 276 to
    50,049 actions (float32) and 1,090 to 51,947 (float64). Here the quickest falls: one start
    moved by 0.5e-6 rad in float32 (276 actions), by 1e-6 rad in float64 (1,090)."""
    saved = torch.load(DATA / "marginal_double_pole_champion.pt", weights_only=True)
    settings = dict(saved["task"], rollout="eager", figure_steps=10)
    genome = saved["genome"]
    literature = float(settings["max_steps"])  # the fitness its run recorded
    assert CartPoleTask(**settings).solved(genome, literature)
    for dtype, move in (("float32", 5e-7), ("float64", 1e-6)):
        robust = CartPoleTask(**dict(settings, dtype=dtype, robust_starts=1, robust_perturbation=move))
        assert not robust.solved(genome.to(robust.torch_dtype), literature)


def test_the_summary_takes_the_steps_the_success_test_saw_and_they_are_a_fresh_rollouts(monkeypatch):
    """The run's summary reports the best genome's steps from the start state; where the
    success test has seen that genome (its fitness is those steps), no rollout runs again."""
    settings = dict(poles=1, max_steps=300, robust_starts=2)
    task = CartPoleTask(**settings)
    genomes = (torch.rand(24, task.n_genes, generator=torch.Generator().manual_seed(5)) * 2 - 1) * 10
    fitness = task.fitness(genomes)
    best = int(fitness.argmax())
    task.solved(genomes[best], float(fitness[best]))
    fresh = CartPoleTask(**settings).summary(genomes[best])  # a new task: nothing remembered
    calls = []
    monkeypatch.setattr(task, "balance", lambda *args: calls.append(args))
    assert task.summary(genomes[best]) == fresh == {"balance_steps": int(fitness[best])}
    assert not calls and 0 < fresh["balance_steps"]
