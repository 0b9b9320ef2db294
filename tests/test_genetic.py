"""What the genetic optimizers (SGA, MGA) do beyond the contract every optimizer keeps
(tests/test_optimizer_contract.py): elitism, binary genomes, several tensors, bounds."""
import pytest
import torch
from torch import nn

from neuroevo import MGAOptimizer, SGAOptimizer, module_population, population_forward, real_population

OPTIMIZERS = {"sga": SGAOptimizer, "mga": MGAOptimizer}


def sphere_fitness(pop):
    return 1 / (1 + ((pop - 0.5) ** 2).sum(1))


def make(name, pop, seed=0, **kw):
    kw.setdefault("mutation_scale", 0.3)
    return OPTIMIZERS[name](pop, generator=torch.Generator().manual_seed(seed), **kw)


@pytest.mark.parametrize("name", OPTIMIZERS)
@pytest.mark.parametrize("n_elite", [1, 3])
def test_elitism_keeps_the_fittest_strings_unchanged(name, n_elite):
    pop = real_population(16, 6, (-1, 1), generator=torch.Generator().manual_seed(2))
    opt = make(name, pop, elitism=n_elite, mutation="gene")
    for _ in range(5):
        fitness = sphere_fitness(pop)
        order = torch.argsort(fitness, descending=True, stable=True)[:n_elite]
        elites = pop[order].clone()
        opt.step(fitness)
        assert torch.equal(pop[:n_elite], elites)


def test_mga_best_fitness_never_decreases_with_elitism():
    pop = real_population(20, 6, (-3, 3), generator=torch.Generator().manual_seed(0))
    opt = make("mga", pop)
    bests = [opt.step(sphere_fitness(pop)).best for _ in range(30)]
    assert all(b2 >= b1 for b1, b2 in zip(bests, bests[1:])) and bests[-1] > bests[0]


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_binary_genomes_stay_binary(name):
    for dtype in (torch.bool, torch.uint8):
        pop = (torch.rand(20, 16, generator=torch.Generator().manual_seed(5)) < 0.5).to(dtype)
        opt = make(name, pop)
        for _ in range(5):
            opt.step(pop.sum(1).double())
        assert pop.dtype == dtype and set(pop.unique().tolist()) <= {0, 1}


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_module_population_of_several_tensors_improves(name):
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(1, 8), nn.Tanh(), nn.Linear(8, 1))
    params = module_population(net, 40)
    x = torch.linspace(-1, 1, 32).unsqueeze(1)
    target = torch.sin(3 * x)

    def fitness():
        y = population_forward(net, params, x)
        return 1 / (1 + ((y - target) ** 2).mean((1, 2)))

    opt = make(name, params.values(), mutation_scale=0.2, elitism=1)
    first = opt.step(fitness).best
    for _ in range(40):
        last = opt.step(fitness).best
    assert last > first


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_bounds_must_hold_the_population_and_apply_to_real_genomes_only(name):
    with pytest.raises(ValueError, match="outside bounds"):
        OPTIMIZERS[name](torch.full((10, 3), 2.0), bounds=(-1, 1))
    with pytest.raises(ValueError, match="real genomes only"):
        OPTIMIZERS[name](torch.zeros(10, 3, dtype=torch.bool), bounds=(-1, 1))
    with pytest.raises(TypeError, match="floating .* or bool/uint8"):
        OPTIMIZERS[name](torch.zeros(10, 3, dtype=torch.int64))
