"""ASAGA (the reconstructed baseline): its adaptive rates, Metropolis acceptance, cooling, the
two-evaluation closure interface and its cost count (the contract every optimizer keeps is
checked in tests/test_optimizer_contract.py)."""
import math

import pytest
import torch

from neuroevo import ASAGAOptimizer, binary_population, real_population
from neuroevo.optim.asaga import adaptive_probability, metropolis_accept
from neuroevo.benchmarks.functions import onemax


def make(pop, seed=0, **kw):
    return ASAGAOptimizer(pop, generator=torch.Generator().manual_seed(seed), **kw)


def sphere(pop):
    return 1 / (1 + ((pop - 0.5) ** 2).sum(1))


class Counting:
    """A closure that records the population it saw at each call."""

    def __init__(self, pop, fitness_fn, fail_at=None):
        self.pop, self.fitness_fn, self.seen, self.fail_at = pop, fitness_fn, [], fail_at

    def __call__(self):
        self.seen.append(self.pop.clone())
        if len(self.seen) == self.fail_at:
            raise RuntimeError("simulated failure")
        return self.fitness_fn(self.pop)


# --- the adaptive probabilities (Srinivas and Patnaik 1994) --------------------------------

def test_adaptive_probability_hand_computed():
    fitness = torch.tensor([1.0, 2.0, 3.0, 4.5, 6.0])  # mean 3.3, max 6
    f_max, f_mean = fitness.max(), fitness.mean()
    got = adaptive_probability(fitness, f_max, f_mean, high=1.0, low=0.0)
    # below the mean: high; 4.5 is (6 - 4.5) / (6 - 3.3) = 0.5556 of the way; the max: low
    expected = torch.tensor([1.0, 1.0, 1.0, 1.5 / 2.7, 0.0], dtype=torch.float64)
    assert torch.allclose(got, expected, atol=1e-12)


def test_adaptive_probability_srinivas_patnaik_mutation_case():
    # k2 = k4 = 0.5, fmax = 10, favg = 4: f = 7 gives 0.5 (10 - 7) / 6 = 0.25; f = 2 gives k4.
    got = adaptive_probability(torch.tensor([7.0, 2.0, 10.0, 4.0]), 10.0, 4.0, high=0.5, low=0.0)
    assert got.tolist() == pytest.approx([0.25, 0.5, 0.0, 0.5])


def test_adaptive_probability_with_a_floor_and_a_flat_population():
    # pm_low = 0.005 at the max, linear to pm = 0.5 at the mean: halfway is 0.2525.
    assert float(adaptive_probability(8.0, 10.0, 6.0, high=0.5, low=0.005)) == pytest.approx(0.2525)
    assert float(adaptive_probability(10.0, 10.0, 6.0, high=0.5, low=0.005)) == pytest.approx(0.005)
    # Every individual equally fit: nothing is protected, all get the high value (no 0/0).
    flat = adaptive_probability(torch.full((4,), 3.0), 3.0, 3.0, high=0.8, low=0.1)
    assert flat.tolist() == [0.8] * 4


# --- Metropolis acceptance ---------------------------------------------------------------

def test_better_or_equal_children_are_always_accepted():
    g = torch.Generator().manual_seed(0)
    parent = torch.rand(1000, generator=g, dtype=torch.float64)
    child = parent + torch.rand(1000, generator=g, dtype=torch.float64)
    child[:100] = parent[:100]  # ties
    for temperature in (1e-12, 1.0, 1e12):
        assert bool(metropolis_accept(parent, child, temperature, g).all())


@pytest.mark.parametrize("delta,temperature", [(0.5, 1.0), (1.0, 1.0), (2.0, 1.0), (0.3, 0.1)])
def test_worse_children_are_accepted_at_the_metropolis_frequency(delta, temperature):
    n = 200_000
    expected = math.exp(-delta / temperature)
    parent = torch.full((n,), 5.0, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    frequency = float(metropolis_accept(parent, parent - delta, temperature, g).double().mean())
    # Binomial standard error sqrt(p (1 - p) / n) <= 0.0011; allow 5 of them.
    assert abs(frequency - expected) < 5 * math.sqrt(expected * (1 - expected) / n)


def test_a_frozen_temperature_rejects_every_worse_child():
    parent = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
    accepted = metropolis_accept(parent, torch.tensor([0.999, 1.0, 2.0], dtype=torch.float64), 0.0,
                                 torch.Generator().manual_seed(0))
    assert accepted.tolist() == [False, True, True]


# --- the optimizer ---------------------------------------------------------------------

def test_temperature_cools_geometrically_and_is_saved():
    pop = torch.rand(10, 3, generator=torch.Generator().manual_seed(0))
    opt = make(pop, t0=2.0, cooling=0.5, mutation_scale=0.2)
    seen = []
    for _ in range(5):
        seen.append(opt.temperature)
        opt.step(lambda: sphere(pop))
    assert seen == [2.0, 1.0, 0.5, 0.25, 0.125] and opt.temperature == 0.0625
    assert opt.state_dict()["state"]["temperature"] == 0.0625
    opt = make(pop, t0=3.0, cooling=0.9, mutation_scale=0.2)
    for _ in range(7):
        opt.step(lambda: sphere(pop))
    assert opt.temperature == pytest.approx(3.0 * 0.9**7)


def test_step_evaluates_the_offspring_then_writes_the_accepted_population():
    g = torch.Generator().manual_seed(2)
    pop = binary_population(20, 16, generator=g)
    for t0, all_accepted in ((1e-12, False), (1e12, True)):
        start = pop.clone()
        # The offspring (second call) are all judged worse than any parent.
        closure = Counting(pop, lambda p: onemax(p) + 1 if len(closure.seen) == 1
                           else torch.zeros(20))
        opt = make(pop, seed=3, t0=t0, elitism=2)
        opt.step(closure)
        first, offspring = closure.seen
        assert torch.equal(first, start) and not torch.equal(offspring, start)
        elite = torch.argsort(onemax(start), descending=True, stable=True)[:2]
        assert torch.equal(pop[:2], start[elite]) and torch.equal(offspring[:2], start[elite])
        if all_accepted:  # at T = 1e12 every child replaces its parent
            assert torch.equal(pop, offspring) and opt.acceptance_rate == 1.0
        else:  # at T ~ 0 every worse child is rejected: each row is a parent's copy
            assert opt.acceptance_rate == 0.0
            assert all(bool((row == start).all(1).any()) for row in pop)
        pop.copy_(start)


def test_each_child_is_judged_against_its_own_parent():
    # No crossover, exactly one bit flipped per child: a child's parent is the one current string
    # one bit away. At T ~ 0 a child replaces it iff it gained a one (OneMax).
    g = torch.Generator().manual_seed(11)
    pop = binary_population(20, 64, generator=g)
    start = pop.clone()
    closure = Counting(pop, onemax)
    opt = make(pop, seed=12, pc=0.0, pc_low=0.0, pm=1.0, pm_low=1.0, mutation="string",
               t0=1e-12, elitism=0)
    opt.step(closure)
    offspring = closure.seen[1]
    for k, child in enumerate(offspring):
        (parent,) = ((child ^ start).sum(1) == 1).nonzero().flatten().tolist()
        expected = child if onemax(child) > onemax(start[parent]) else start[parent]
        assert torch.equal(pop[k], expected), k
    assert 0 < opt.acceptance_rate < 1


def test_mutation_probability_follows_the_parent_fitness():
    # Row 0 is the fittest (pm_low = 0: copied exactly); all others are below the mean
    # (pm = 1 per gene: complemented). No crossover, everything accepted.
    g = torch.Generator().manual_seed(4)
    pop = binary_population(30, 24, generator=g)
    fitness = torch.ones(30, dtype=torch.float64)
    fitness[0] = 2.0
    start = pop.clone()
    closure = Counting(pop, lambda p: fitness)
    opt = make(pop, seed=5, pc=0.0, pc_low=0.0, pm=1.0, pm_low=0.0, t0=1e12, elitism=0)
    stats = opt.step(closure)
    offspring = closure.seen[1]
    for row in offspring:
        assert torch.equal(row, start[0]) or bool((row == ~start[1:]).all(1).any())
    from_best = sum(torch.equal(row, start[0]) for row in offspring)
    assert 0 < from_best < 30 and stats.pm == pytest.approx(1 - from_best / 30)


def test_crossover_probability_follows_the_fitter_parent():
    # Row 0 is the fittest (pc_low = 0: its pairs never cross); all others are below the mean
    # (pc = 1: their pairs always cross). Real genes, all distinct; no mutation, all accepted.
    g = torch.Generator().manual_seed(9)
    pop = torch.rand(30, 6, generator=g, dtype=torch.float64)
    fitness = torch.ones(30, dtype=torch.float64)
    fitness[0] = 10.0
    start = pop.clone()
    closure = Counting(pop, lambda p: fitness)
    opt = make(pop, seed=10, pc=1.0, pc_low=0.0, pm=0.0, pm_low=0.0, t0=1e12, elitism=0)
    opt.step(closure)
    is_copy = [bool((row == start).all(1).any()) for row in closure.seen[1]]
    has_best_genes = [bool((row == start[0]).any()) for row in closure.seen[1]]
    assert any(has_best_genes) and not all(is_copy)
    assert all(copy for copy, best in zip(is_copy, has_best_genes) if best)


def test_flat_fitness_applies_the_high_rates_and_stats_report_them():
    pop = torch.rand(12, 4, generator=torch.Generator().manual_seed(6))
    opt = make(pop, pc=0.7, pc_low=0.1, pm=0.3, pm_low=0.01, mutation_scale=0.2)
    stats = opt.step(lambda: torch.ones(12))
    assert stats.pm == pytest.approx(0.3) and opt.pm == pytest.approx(0.3)
    assert opt.pc == pytest.approx(0.7)
    assert stats.n_capped == 0 and stats.generation == 0 and opt.generation == 1


def test_evaluations_are_counted_two_populations_a_step():
    pop = torch.rand(15, 3, generator=torch.Generator().manual_seed(7))
    opt = make(pop, mutation_scale=0.2)
    closure = Counting(pop, sphere)
    for _ in range(4):
        opt.step(closure)
    assert len(closure.seen) == 8 and opt.evaluations == 8 * 15
    assert opt.state_dict()["state"]["evaluations"] == 120


def test_a_plain_fitness_tensor_is_refused():
    pop = torch.rand(10, 3)
    before = pop.clone()
    opt = make(pop)
    with pytest.raises(TypeError, match="needs a closure"):
        opt.step(sphere(pop))
    assert torch.equal(pop, before) and opt.generation == 0 and opt.evaluations == 0


def test_a_failed_offspring_evaluation_leaves_everything_as_it_was():
    start = torch.rand(16, 4, generator=torch.Generator().manual_seed(8))
    pop, clean = start.clone(), start.clone()
    opt, reference = make(pop, seed=1, mutation_scale=0.3), make(clean, seed=1, mutation_scale=0.3)
    with pytest.raises(RuntimeError, match="simulated failure"):
        opt.step(Counting(pop, sphere, fail_at=2))
    assert torch.equal(pop, start) and opt.generation == 0
    assert opt.step(lambda: sphere(pop)) == reference.step(lambda: sphere(clean))
    assert torch.equal(pop, clean)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_improves_onemax(seed):
    g = torch.Generator().manual_seed(seed)
    pop = binary_population(50, 64, generator=g)
    opt = ASAGAOptimizer(pop, generator=g)
    bests = [opt.step(lambda: onemax(pop)).best for _ in range(100)]
    assert all(b2 >= b1 for b1, b2 in zip(bests, bests[1:]))  # elitism keeps the best
    assert bests[-1] > bests[0] and bests[-1] >= 56


def test_bounds_are_respected_in_the_offspring_and_the_population():
    pop = real_population(30, 4, (-1, 1), generator=torch.Generator().manual_seed(3))
    opt = make(pop, bounds=(-1, 1), mutation_scale=5.0, pm=1.0)
    closure = Counting(pop, sphere)
    for _ in range(10):
        opt.step(closure)
        assert pop.min() >= -1 and pop.max() <= 1
    seen = torch.stack(closure.seen)
    assert seen.min() >= -1 and seen.max() <= 1 and bool((seen.abs() == 1).any())


def test_binary_genomes_stay_binary_and_several_tensors_work():
    for dtype in (torch.bool, torch.uint8):
        pop = (torch.rand(20, 16, generator=torch.Generator().manual_seed(5)) < 0.5).to(dtype)
        opt = make(pop)
        for _ in range(5):
            opt.step(lambda: pop.sum(1).double())
        assert pop.dtype == dtype and set(pop.unique().tolist()) <= {0, 1}
    g = torch.Generator().manual_seed(6)
    a, b = torch.rand(20, 3, generator=g), torch.rand(20, 2, 2, generator=g)
    groups = [{"params": [a], "bounds": (0, 1)}, {"params": [b], "mutation_scale": 0.05}]
    opt = ASAGAOptimizer(groups, mutation_scale=0.5, generator=g)

    def fitness():
        return 1 / (1 + (a**2).sum(1) + (b**2).sum((1, 2)))

    first = opt.step(fitness).best
    for _ in range(20):
        last = opt.step(fitness).best
    assert last > first and a.min() >= 0 and a.max() <= 1
