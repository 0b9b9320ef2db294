"""The paper's MGA rules, eqs. (1) and (2), against hand-computed cases."""
import pytest
import torch

from neuroevo import MGAOptimizer
from neuroevo.optim.mga import cap_fitness, next_mutation_probability


def test_capping_at_above_and_below_k_times_mean():
    # mean = 2.0, k = 1.5: threshold 3.0. 1 and 2 are below, 3 is at it, 4 and 0 ... above/below.
    fitness = torch.tensor([1.0, 2.0, 3.0, 4.0, 0.0])
    capped, n_capped = cap_fitness(fitness, k=1.5)
    assert torch.equal(capped, torch.tensor([1.0, 2.0, 3.0, 3.0, 0.0]))
    assert int(n_capped) == 1  # only the 4.0 was lowered; the value at the threshold stays 3.0


def test_capping_uses_the_mean_of_the_raw_population():
    fitness = torch.tensor([0.0, 0.0, 0.0, 10.0])  # mean 2.5, k = 2: cap at 5
    capped, n_capped = cap_fitness(fitness, k=2.0)
    assert capped.tolist() == [0.0, 0.0, 0.0, 5.0] and int(n_capped) == 1


def test_capping_with_k_one_caps_everything_above_the_mean():
    capped, n_capped = cap_fitness(torch.tensor([1.0, 2.0, 6.0]), k=1.0)
    assert capped.tolist() == [1.0, 2.0, 3.0] and int(n_capped) == 1


def test_mutation_probability_decays_floors_and_resets():
    kw = dict(pm0=0.5, pm_low=0.1, k1=0.5, n_reset=3)
    assert next_mutation_probability(0.5, 0, **kw) == (0.25, 0)
    assert next_mutation_probability(0.25, 2, **kw) == (0.125, 2)
    # 0.125 * 0.5 = 0.0625 <= pm_low: pm stays where it is, as eq. (2) is printed.
    assert next_mutation_probability(0.125, 1, **kw) == (0.125, 1)
    # n_reset unchanged generations: back to pm0, and the count starts again.
    assert next_mutation_probability(0.125, 3, **kw) == (0.5, 0)


def _row_differing_from_row_0(pop):
    """A row whose string differs from row 0, where the elite (the last fittest) sits."""
    for j in range(1, len(pop)):
        if not torch.equal(pop[j], pop[0]):
            return j
    raise AssertionError("population collapsed to one string")


def test_optimizer_follows_eq2_over_a_crafted_history():
    # History of the fittest string: True = a new string is fittest, False = the same as before.
    history = [True, True, False, False, False, True, True, True, False, False, False]
    # Hand-computed with pm0 = 0.8, k1 = 0.5, pm_low = 0.05, n_reset = 2:
    # gen 0 breeds with pm0; gen 1 decays; gens 2-3 unchanged -> reset at the second; gen 4
    # unchanged (count 1) decays; new bests decay to 0.1, where 0.1 * 0.5 <= 0.05 holds pm;
    # two more unchanged generations reset it again.
    expected = [0.8, 0.4, 0.2, 0.8, 0.4, 0.2, 0.1, 0.1, 0.1, 0.8, 0.4]
    g = torch.Generator().manual_seed(3)
    pop = torch.rand(30, 8, generator=g)
    opt = MGAOptimizer(pop, pm0=0.8, k1=0.5, pm_low=0.05, n_reset=2, mutation="gene",
                       mutation_scale=0.5, generator=g)
    for new_best, pm in zip(history, expected):
        best_row = _row_differing_from_row_0(pop) if new_best else 0
        fitness = torch.ones(30)
        fitness[best_row] = 10.0
        stats = opt.step(fitness)
        assert stats.best_changed == new_best
        assert stats.pm == pytest.approx(pm) and opt.pm == pytest.approx(pm)
