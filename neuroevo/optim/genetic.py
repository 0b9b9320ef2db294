"""What the genetic optimizers (SGA, MGA, ASAGA) share on top of `neuroevo.optim.base`: the
settings of genes and strings, the count of generations the fittest string has stayed the same,
and the breeding of the next generation from the plain operators of `neuroevo.optim.operators`.

Settings that act on single genes (``mutation_scale``, ``bounds``) may differ between param
groups; those that act on whole strings (``population_keys``) must agree.
"""
import math

import torch

from neuroevo.genomes import check_bounds
from neuroevo.optim.base import MAX_COUNT, GenerationStats, PopulationOptimizer, check_count, check_range
from neuroevo.optim.operators import mutate, mutation_mask, reproduce


class GeneticOptimizer(PopulationOptimizer):
    """Base class of the genetic optimizers: binary or real strings, elitism, crossover and
    mutation. Subclasses extend ``population_keys``, check their own hyperparameters in
    ``check_group`` (after ``super().check_group``) and implement ``step``."""

    binary_genomes = True
    population_keys = ("pc", "elitism", "mutation")

    def __init__(self, params, defaults, generator=None):
        super().__init__(params, defaults, generator)
        self.stagnation = 0  # consecutive generations the fittest string has stayed the same

    def check_group(self, group):
        group["mutation_scale"] = check_range("mutation_scale", group["mutation_scale"], 0, math.inf,
                                              lo_open=True, hi_open=True)
        group["pc"] = check_range("pc", group["pc"], 0, 1)
        check_count("elitism", group["elitism"], 0, self.population_size - 1)
        if group["mutation"] not in ("gene", "string"):
            raise ValueError(f"mutation must be 'gene' or 'string', got {group['mutation']!r}")
        if group["bounds"] is None:
            return
        lo, hi = group["bounds"] = check_bounds(group["bounds"])
        for p in group["params"]:
            if not p.is_floating_point():
                raise ValueError("bounds apply to real genomes only; this group holds binary ones")
            if bool(((p < lo) | (p > hi)).any()):
                raise ValueError(f"the population lies outside bounds {(lo, hi)}")

    def _pieces(self):
        return [(p, p.reshape(self.population_size, -1), group)
                for group in self.param_groups for p in group["params"]]

    def _track_best(self, fitness):
        index, changed = super()._track_best(fitness)
        self.stagnation = 0 if changed else self.stagnation + 1
        return index, changed

    def _next_generation(self, fitness, selection_fitness, pm, n_capped, best_changed):
        """Breed and write the next generation; return this generation's statistics.

        The ``elitism`` fittest strings by raw ``fitness`` are copied unchanged to the first
        rows (ties keep the lower row, so a surviving elite stays the fittest on a tie); the
        other rows are children of ``reproduce`` on ``selection_fitness``, then ``mutate``.
        """
        pieces = self._pieces()
        group0 = self.param_groups[0]
        n_elite = group0["elitism"]
        elite = torch.argsort(fitness, descending=True, stable=True)[:n_elite]
        children = reproduce([flat for _, flat, _ in pieces], selection_fitness,
                             self.population_size - n_elite, group0["pc"], self.generator)
        widths = [flat.shape[1] for _, flat, _ in pieces]
        hits = mutation_mask(len(children[0]), sum(widths), pm, group0["mutation"] == "string",
                             self.generator, self.device).split(widths, dim=1)
        for (param, flat, group), child, hit in zip(pieces, children, hits):
            child = mutate(child, hit, self.generator, scale=group["mutation_scale"], bounds=group["bounds"])
            param.copy_(torch.cat((flat[elite], child)).view_as(param))
        stats = GenerationStats(self.generation, float(fitness.max()), float(fitness.mean()),
                                int(n_capped), float(pm), best_changed, int(torch.argmax(fitness)))
        self.generation += 1
        return stats

    def _algorithm_state(self):
        return {"stagnation": self.stagnation}

    def _check_algorithm_state(self, state):
        check_count("stagnation", state["stagnation"], 0, MAX_COUNT)

    def _load_algorithm_state(self, state):
        self.stagnation = state["stagnation"]
