"""The torch.optim-shaped contract of every genetic optimizer (docs/design.md section 1.1)."""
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
def test_step_replaces_the_population_in_place_and_reports(name):
    pop = real_population(20, 5, (-2, 2), generator=torch.Generator().manual_seed(1))
    before, storage = pop.clone(), pop.data_ptr()
    opt = make(name, pop)
    fitness = sphere_fitness(pop)
    stats = opt.step(fitness)
    assert pop.data_ptr() == storage and not torch.equal(pop, before)
    assert stats.generation == 0 and opt.generation == 1
    assert stats.best == pytest.approx(float(fitness.max()))
    assert stats.mean == pytest.approx(float(fitness.mean()))
    assert stats.best_index == int(fitness.argmax()) and stats.best_changed
    assert opt.step(lambda: sphere_fitness(pop)).generation == 1  # a closure works too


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
def test_bounds_are_always_respected(name):
    pop = real_population(30, 4, (-1, 1), generator=torch.Generator().manual_seed(3))
    opt = make(name, pop, bounds=(-1, 1), mutation_scale=5.0,
               **({"pm": 0.9} if name == "sga" else {"pm0": 1.0}))
    hit_edge = False
    for _ in range(20):
        opt.step(sphere_fitness(pop) * 0 + 1)  # flat fitness: mutation drives everything
        assert pop.min() >= -1 and pop.max() <= 1
        hit_edge |= bool((pop.abs() == 1).any())
    assert hit_edge  # the scale is large enough that clamping really happened


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_state_dict_round_trip_resumes_exactly(name, tmp_path):
    def run(pop, opt, n):
        return [opt.step(sphere_fitness(pop)) for _ in range(n)]

    start = real_population(24, 7, (-2, 2), generator=torch.Generator().manual_seed(4))
    straight = start.clone()
    straight_stats = run(straight, make(name, straight, seed=9, bounds=(-2, 2)), 20)

    first = start.clone()
    opt = make(name, first, seed=9, bounds=(-2, 2))
    resumed_stats = run(first, opt, 10)
    torch.save({"population": first, "optimizer": opt.state_dict()}, tmp_path / "ck.pt")
    saved = torch.load(tmp_path / "ck.pt", weights_only=True)
    pop = saved["population"]
    fresh = make(name, pop, seed=12345, bounds=(-2, 2))  # another seed: the state must win
    fresh.load_state_dict(saved["optimizer"])
    resumed_stats += run(pop, fresh, 10)
    assert torch.equal(pop, straight)
    assert resumed_stats == straight_stats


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


def test_param_groups_may_differ_in_gene_settings_only():
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(10, 3, generator=g), torch.rand(10, 2, generator=g)
    opt = MGAOptimizer([{"params": [a], "mutation_scale": 0.01}, {"params": [b], "bounds": (0, 1)}],
                       mutation_scale=0.5, generator=g)
    assert [grp["mutation_scale"] for grp in opt.param_groups] == [0.01, 0.5]
    with pytest.raises(ValueError, match="k acts on whole strings"):
        MGAOptimizer([{"params": [a]}, {"params": [b], "k": 3.0}])


BAD_HYPERPARAMETERS = [
    ("sga", "pc", -0.1), ("sga", "pc", 1.5), ("sga", "pc", "high"), ("sga", "pm", 1.01),
    ("sga", "pm", float("nan")), ("sga", "elitism", 10), ("sga", "elitism", -1),
    ("sga", "elitism", 1.5), ("sga", "mutation", "bit"), ("sga", "mutation_scale", 0.0),
    ("sga", "bounds", (1.0, -1.0)), ("sga", "bounds", (0.0, float("inf"))), ("sga", "bounds", "ab"),
    ("mga", "pm0", 0.0), ("mga", "pm0", 1.2), ("mga", "pm_low", -0.01), ("mga", "pm_low", 0.6),
    ("mga", "k", 0.5), ("mga", "k1", 0.0), ("mga", "k1", 1.1), ("mga", "n_reset", 0),
    ("mga", "n_reset", 2.5), ("mga", "elitism", 10), ("mga", "mutation_scale", -1.0),
]


@pytest.mark.parametrize("name,key,value", BAD_HYPERPARAMETERS)
def test_out_of_range_hyperparameters_name_the_argument(name, key, value):
    pop = torch.rand(10, 3) * 0.5
    with pytest.raises(ValueError, match=key if key != "bounds" else "bounds"):
        OPTIMIZERS[name](pop, **{key: value})


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_bad_fitness_is_refused_with_the_reason(name):
    pop = torch.rand(10, 3)
    opt = make(name, pop)
    before = pop.clone()
    cases = [
        (torch.ones(9), ValueError, r"shape \(10,\)"),
        (torch.ones(10, 1), ValueError, r"shape \(10,\)"),
        (torch.tensor([1.0] * 9 + [float("nan")]), ValueError, r"non-finite .*individuals \[9\]"),
        (torch.tensor([1.0] * 9 + [float("inf")]), ValueError, "non-finite"),
        (torch.tensor([1.0] * 9 + [-0.5]), ValueError, "negative"),
        ([1.0] * 10, TypeError, "must be a tensor"),
        (torch.ones(10, dtype=torch.bool), TypeError, "real numbers"),
    ]
    for fitness, error, message in cases:
        with pytest.raises(error, match=message):
            opt.step(fitness)
    assert torch.equal(pop, before) and opt.generation == 0  # nothing was changed


def test_bad_populations_are_refused():
    with pytest.raises(ValueError, match="leading dimension P = 10"):
        MGAOptimizer([torch.rand(10, 3), torch.rand(9, 3)])
    with pytest.raises(ValueError, match="at least 2"):
        MGAOptimizer(torch.rand(1, 3))
    with pytest.raises(ValueError, match="leading population dimension"):
        MGAOptimizer(torch.tensor(1.0))
    with pytest.raises(TypeError, match="floating .* or bool/uint8"):
        MGAOptimizer(torch.zeros(10, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="outside bounds"):
        MGAOptimizer(torch.full((10, 3), 2.0), bounds=(-1, 1))
    with pytest.raises(ValueError, match="real genomes only"):
        MGAOptimizer(torch.zeros(10, 3, dtype=torch.bool), bounds=(-1, 1))
    with pytest.raises(TypeError, match="torch.Generator"):
        MGAOptimizer(torch.rand(10, 3), generator=0)


def test_global_seed_makes_the_default_generator_repeatable():
    results = []
    for _ in range(2):
        torch.manual_seed(7)
        pop = torch.rand(10, 4)
        opt = MGAOptimizer(pop, mutation_scale=0.2)
        for _ in range(3):
            opt.step(sphere_fitness(pop))
        results.append(pop.clone())
    assert torch.equal(*results)


def test_is_a_torch_optimizer():
    assert isinstance(MGAOptimizer(torch.rand(4, 2)), torch.optim.Optimizer)
