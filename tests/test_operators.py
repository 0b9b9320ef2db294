"""The simple GA's operators: selection, one-point crossover, mutation."""
import pytest
import torch

from neuroevo.optim.operators import mutate, mutation_mask, one_point_crossover, reproduce, roulette_select


def test_roulette_frequencies_are_proportional_to_fitness():
    fitness = torch.tensor([1.0, 2.0, 3.0, 4.0, 0.0])
    n = 200_000
    picks = roulette_select(fitness, n, torch.Generator().manual_seed(0))
    freq = torch.bincount(picks, minlength=5).double() / n
    # Binomial standard error is at most 0.0011 here; 0.005 is about 4.5 of them.
    assert torch.allclose(freq, fitness.double() / fitness.sum(), atol=0.005)
    assert freq[4] == 0  # zero fitness is never reproduced


def test_roulette_on_an_all_zero_population_is_uniform():
    picks = roulette_select(torch.zeros(4), 40_000, torch.Generator().manual_seed(1))
    freq = torch.bincount(picks, minlength=4).double() / 40_000
    assert torch.allclose(freq, torch.full((4,), 0.25, dtype=torch.float64), atol=0.01)


def test_one_point_crossover_exchanges_tails():
    n, D = 2000, 7
    a, b = torch.zeros(n, D), torch.ones(n, D)
    ca, cb = one_point_crossover([a], [b], 1.0, torch.Generator().manual_seed(0))
    ca, cb = ca[0], cb[0]
    sites = (ca == 0).sum(1)  # child A keeps the head of A: genes 0 .. c-1
    for i in range(n):
        c = int(sites[i])
        assert torch.equal(ca[i], torch.cat((torch.zeros(c), torch.ones(D - c))))
    assert torch.equal(cb, 1 - ca)
    # Sites are uniform on 1 .. D-1: each of the 6 sites about 1/6 of the time, never 0 or D.
    counts = torch.bincount(sites, minlength=D + 1)
    assert counts[0] == 0 and counts[D] == 0
    assert ((counts[1:D].double() / n - 1 / 6).abs() < 0.03).all()


def test_crossover_probability_and_split_genomes():
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a, b = torch.rand(500, 9, generator=g1), torch.rand(500, 9, generator=g1)
    g2.set_state(g1.get_state())
    whole = one_point_crossover([a], [b], 0.5, g1)
    split = one_point_crossover([a[:, :4], a[:, 4:]], [b[:, :4], b[:, 4:]], 0.5, g2)
    # A genome split across tensors crosses exactly like the same genome in one tensor.
    assert torch.equal(whole[0][0], torch.cat(split[0], 1))
    assert torch.equal(whole[1][0], torch.cat(split[1], 1))
    crossed = (whole[0][0] != a).any(1).double().mean()
    assert abs(crossed - 0.5) < 0.06  # pc = 0.5 of the pairs exchange a tail
    unchanged = one_point_crossover([a], [b], 0.0, g1)
    assert torch.equal(unchanged[0][0], a) and torch.equal(unchanged[1][0], b)


def test_reproduce_makes_children_only_from_selected_parents():
    pop = torch.arange(6.0).repeat(4, 1).T  # row i is all i
    fitness = torch.tensor([0.0, 0.0, 1.0, 0.0, 1.0, 0.0])
    children = reproduce([pop], fitness, 5, 1.0, torch.Generator().manual_seed(0))[0]
    assert children.shape == (5, 4)
    assert set(children.flatten().tolist()) <= {2.0, 4.0}


@pytest.mark.parametrize("pm", [0.0, 0.05, 0.5])
def test_per_gene_and_per_string_mutation_rates(pm):
    g = torch.Generator().manual_seed(2)
    per_gene = mutation_mask(4000, 20, pm, False, g)
    assert abs(per_gene.double().mean() - pm) < 0.005
    per_string = mutation_mask(4000, 20, pm, True, g)
    assert per_string.sum(1).max() <= 1  # at most one gene of a string
    assert abs(per_string.any(1).double().mean() - pm) < 0.025
    if pm > 0:  # the mutated gene is uniform over the string
        sites = per_string.nonzero()[:, 1]
        assert sites.min() == 0 and sites.max() == 19


def test_mutation_flips_bits_and_adds_bounded_noise_within_bounds():
    g = torch.Generator().manual_seed(4)
    bits = torch.zeros(100, 30, dtype=torch.bool)
    hit = mutation_mask(100, 30, 0.3, False, g)
    assert torch.equal(mutate(bits, hit, g), hit)
    as_uint8 = mutate(bits.to(torch.uint8), hit, g)
    assert as_uint8.dtype == torch.uint8 and torch.equal(as_uint8.bool(), hit)
    x = torch.zeros(100, 30)
    y = mutate(x, hit, g, scale=0.25)
    assert torch.equal(y != 0, hit) and y.abs().max() <= 0.25
    near_edge = torch.full((100, 30), 0.95)
    clamped = mutate(near_edge, torch.ones(100, 30, dtype=torch.bool), g, scale=0.5, bounds=(-1.0, 1.0))
    assert clamped.max() <= 1.0 and (clamped == 1.0).any()
