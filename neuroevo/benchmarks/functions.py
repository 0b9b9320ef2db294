"""SGA against MGA on standard test functions, over fixed seeds.

    python -m neuroevo.benchmarks.functions [--seeds 20] [--generations 100]

OneMax (binary genes, fitness = number of ones) and the shifted sphere and Rastrigin functions
(real genes in [-5.12, 5.12], optimum shifted to 1.5 in every coordinate, fitness
``1 / (1 + f(x))`` so it is maximized and positive). Both optimizers get the same population
size, crossover probability and mutation scale; the SGA uses the fixed ``pm`` the MGA decays
towards (``pm_low``) and no elitism, as the paper's simple GA. The figure of merit is the best
fitness seen during the run.
"""
import argparse
import math
import statistics

import torch

from neuroevo.genomes import binary_population, real_population
from neuroevo.optim.mga import MGAOptimizer
from neuroevo.optim.sga import SGAOptimizer

SHIFT = 1.5
REAL_BOUNDS = (-5.12, 5.12)


def onemax(bits):
    return bits.sum(-1).to(torch.float64)


def shifted_sphere(x):
    return 1 / (1 + ((x - SHIFT) ** 2).sum(-1))


def shifted_rastrigin(x):
    z = x - SHIFT
    f = 10 * z.shape[-1] + (z**2 - 10 * torch.cos(2 * math.pi * z)).sum(-1)
    return 1 / (1 + f)


PROBLEMS = {
    # name: (fitness, binary?, number of genes, settings shared by both optimizers)
    "onemax": (onemax, True, 64, dict(pc=0.8)),
    "sphere": (shifted_sphere, False, 10, dict(pc=0.8, mutation_scale=0.5, bounds=REAL_BOUNDS)),
    "rastrigin": (shifted_rastrigin, False, 10, dict(pc=0.8, mutation_scale=0.5, bounds=REAL_BOUNDS)),
}
MGA_SETTINGS = dict(pm0=0.5, pm_low=0.02, k=2.5, k1=0.9, n_reset=5, mutation="string")  # pm per string


def best_fitness(algorithm, problem, seed, generations, population=50):
    """The best fitness ``algorithm`` ("sga" or "mga") sees in ``generations`` on ``problem``."""
    fitness_fn, binary, n_genes, shared = PROBLEMS[problem]
    generator = torch.Generator().manual_seed(seed)
    if binary:
        pop = binary_population(population, n_genes, generator=generator)
    else:
        pop = real_population(population, n_genes, REAL_BOUNDS, generator=generator, dtype=torch.float64)
    if algorithm == "mga":
        optimizer = MGAOptimizer(pop, **shared, **MGA_SETTINGS, generator=generator)
    else:
        optimizer = SGAOptimizer(pop, **shared, pm=MGA_SETTINGS["pm_low"], generator=generator)
    best = -math.inf
    for _ in range(generations):
        best = max(best, optimizer.step(fitness_fn(pop)).best)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--generations", type=int, default=100)
    args = parser.parse_args(argv)
    print(f"best fitness over {args.seeds} seeds, {args.generations} generations, population 50")
    print(f"{'problem':<10} {'algorithm':<9} {'median':>10} {'q25':>10} {'q75':>10} {'wins':>5}")
    for problem in PROBLEMS:
        results = {a: [best_fitness(a, problem, s, args.generations) for s in range(args.seeds)]
                   for a in ("sga", "mga")}
        for algorithm, values in results.items():
            other = results["sga" if algorithm == "mga" else "mga"]
            wins = sum(v > o for v, o in zip(values, other))
            q25, _, q75 = statistics.quantiles(values, n=4)
            print(f"{problem:<10} {algorithm:<9} {statistics.median(values):>10.4g} "
                  f"{q25:>10.4g} {q75:>10.4g} {wins:>5}")


if __name__ == "__main__":
    main()
