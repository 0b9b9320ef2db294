"""What the genetic optimizers share: a ``torch.optim``-shaped population optimizer.

The tensors given to an optimizer all have the population size P as their leading dimension;
row ``i`` of every tensor, flattened and laid end to end, is the string of individual ``i``.
``step(fitness)`` takes the fitness of the current population (to maximize) and overwrites the
tensors in place with the next generation. Hyperparameters live in ``param_groups``: those
that act on single genes (``mutation_scale``, ``bounds``) may differ between groups, those
that act on whole strings (``population_keys``) must agree.
"""
import math
from dataclasses import dataclass

import torch

from neuroevo.genomes import check_bounds
from neuroevo.optim.operators import mutate, mutation_mask, reproduce


@dataclass(frozen=True)
class GenerationStats:
    """What one ``step`` saw and did."""

    generation: int  # index of the generation whose fitness was given, from 0
    best: float  # largest raw fitness
    mean: float  # mean raw fitness
    n_capped: int  # individuals whose fitness eq. (1) lowered (always 0 for the simple GA)
    pm: float  # mutation probability used to breed the next generation
    best_changed: bool  # whether the fittest string differs from the previous generation's
    best_index: int  # row of the fittest string in the evaluated population


def check_range(name, value, lo=-math.inf, hi=math.inf, *, lo_open=False, hi_open=False):
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a real number in the interval."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    below = value <= lo if lo_open else value < lo
    above = value >= hi if hi_open else value > hi
    if below or above or math.isnan(value):
        interval = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {value!r}")


def check_count(name, value, lo, hi):
    """Raise ``ValueError`` naming ``name`` unless ``value`` is an integer in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


class GeneticOptimizer(torch.optim.Optimizer):
    """Base class: parameter and fitness checks, the next-generation step, state round trip.

    Subclasses extend ``population_keys``, check their own hyperparameters in ``check_group``
    and implement ``step`` from the plain functions of their own module.
    """

    population_keys = ("pc", "elitism", "mutation")
    # step(fitness) takes the current population's values, however computed (in a batch of
    # several runs, on other processes); False where step must evaluate through a closure.
    accepts_fitness_values = True

    def __init__(self, params, defaults, generator=None):
        if isinstance(params, torch.Tensor):
            params = [params]
        self.population_size = None
        super().__init__(params, defaults)
        device = self.param_groups[0]["params"][0].device
        if generator is None:
            # Drawn from the global generator, so torch.manual_seed makes a run repeatable.
            generator = torch.Generator(device).manual_seed(int(torch.randint(2**62, (1,))))
        if not isinstance(generator, torch.Generator) or generator.device.type != device.type:
            raise TypeError(f"generator must be a torch.Generator on {device}, got {generator!r}")
        self.generator = generator
        self.generation = 0
        self.stagnation = 0  # consecutive generations the fittest string has stayed the same
        self.best_string = None  # the fittest string of the last generation, one tensor a piece

    def add_param_group(self, param_group):
        super().add_param_group(param_group)
        try:
            self._check_params(self.param_groups[-1]["params"])
            self._check_gene_settings(self.param_groups[-1])
            self._check_string_settings(self.param_groups[-1])
            self.check_group(self.param_groups[-1])
        except (ValueError, TypeError):
            self.param_groups.pop()
            raise
        for key in self.population_keys:
            if self.param_groups[-1][key] != self.param_groups[0][key]:
                self.param_groups.pop()
                raise ValueError(f"{key} acts on whole strings and must be the same in every param group")

    def _check_string_settings(self, group):
        check_range("pc", group["pc"], 0, 1)
        check_count("elitism", group["elitism"], 0, self.population_size - 1)
        if group["mutation"] not in ("gene", "string"):
            raise ValueError(f"mutation must be 'gene' or 'string', got {group['mutation']!r}")

    def check_group(self, group):
        """Check the algorithm's own hyperparameters; raise ``ValueError`` naming a bad one."""
        raise NotImplementedError

    def _check_params(self, params):
        for p in params:
            if p.ndim == 0:
                raise ValueError("every population tensor needs a leading population dimension")
            if self.population_size is None:
                self.population_size, self.device = p.shape[0], p.device
            if p.shape[0] != self.population_size:
                raise ValueError(f"all population tensors must share the leading dimension P = "
                                 f"{self.population_size}, got a tensor of shape {tuple(p.shape)}")
            if p.device != self.device:
                raise ValueError(f"all population tensors must be on {self.device}, got {p.device}")
            if not (p.is_floating_point() or p.dtype in (torch.bool, torch.uint8)):
                raise TypeError(f"genomes must be floating (real) or bool/uint8 (binary), got {p.dtype}")
        if self.population_size < 2:
            raise ValueError(f"the population needs at least 2 individuals, got {self.population_size}")

    def _check_gene_settings(self, group):
        check_range("mutation_scale", group["mutation_scale"], 0, lo_open=True)
        if group["bounds"] is None:
            return
        lo, hi = group["bounds"] = check_bounds(group["bounds"])
        for p in group["params"]:
            if not p.is_floating_point():
                raise ValueError("bounds apply to real genomes only; this group holds binary ones")
            if bool(((p < lo) | (p > hi)).any()):
                raise ValueError(f"the initial population lies outside bounds {(lo, hi)}")

    def _fitness(self, fitness):
        """The checked ``(P,)`` float64 fitness from a tensor or a closure returning one."""
        if callable(fitness):
            fitness = fitness()
        if not isinstance(fitness, torch.Tensor):
            raise TypeError(f"fitness must be a tensor, got {type(fitness).__name__}")
        if fitness.shape != (self.population_size,):
            raise ValueError(f"fitness must have shape ({self.population_size},), one value per "
                             f"individual, got {tuple(fitness.shape)}")
        if fitness.dtype == torch.bool or fitness.is_complex():
            raise TypeError(f"fitness must be real numbers, got {fitness.dtype}")
        fitness = fitness.detach().to(self.device, torch.float64)
        for bad, what in ((~torch.isfinite(fitness), "non-finite (NaN or inf)"), (fitness < 0, "negative")):
            if bool(bad.any()):
                where = bad.nonzero().flatten()[:5].tolist()
                raise ValueError(f"fitness has {int(bad.sum())} {what} values (individuals {where}...); "
                                 "roulette selection needs finite fitness >= 0")
        return fitness

    def _pieces(self):
        return [(p, p.reshape(self.population_size, -1), group)
                for group in self.param_groups for p in group["params"]]

    def _track_best(self, fitness):
        """Update ``stagnation`` with this generation's fittest string; True if it changed."""
        best_index = int(torch.argmax(fitness))
        best = [flat[best_index] for _, flat, _ in self._pieces()]
        same = self.best_string is not None and all(map(torch.equal, best, self.best_string))
        self.stagnation = self.stagnation + 1 if same else 0
        self.best_string = [b.clone() for b in best]
        return not same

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
                                int(n_capped), float(pm), best_changed,
                                int(torch.argmax(fitness)))
        self.generation += 1
        return stats

    def state_dict(self):
        """Hyperparameters, generation counters, the last fittest string and the generator state.

        Like ``torch.optim``, the population itself is not included: save its tensors too.
        Loads with ``torch.load(..., weights_only=True)``.
        """
        groups, start = [], 0
        for group in self.param_groups:
            saved = {k: v for k, v in group.items() if k != "params"}
            saved["params"] = list(range(start, start + len(group["params"])))
            start += len(group["params"])
            groups.append(saved)
        return {"state": self._algorithm_state(), "param_groups": groups,
                "generator": self.generator.get_state()}

    def _algorithm_state(self):
        return {"generation": self.generation, "stagnation": self.stagnation,
                "best_string": self.best_string}

    def load_state_dict(self, state_dict):
        saved_groups = state_dict["param_groups"]
        if [len(g["params"]) for g in saved_groups] != [len(g["params"]) for g in self.param_groups]:
            raise ValueError("the state dict's param groups do not match this optimizer's")
        for group, saved in zip(self.param_groups, saved_groups):
            candidate = dict(group, **{k: v for k, v in saved.items() if k != "params"})
            self._check_gene_settings(candidate)
            self._check_string_settings(candidate)
            self.check_group(candidate)
            group.update(candidate)
        state = state_dict["state"]
        self.generation, self.stagnation = int(state["generation"]), int(state["stagnation"])
        best = state["best_string"]
        self.best_string = None if best is None else [b.to(self.device) for b in best]
        self.generator.set_state(state_dict["generator"])
        self._load_algorithm_state(state)

    def _load_algorithm_state(self, state):
        """Restore what a subclass adds to ``_algorithm_state``."""
