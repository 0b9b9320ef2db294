"""The paper's modified genetic algorithm (MGA), section 3: eqs. (1) and (2) with elitism."""
import torch

from neuroevo.optim.base import check_count, check_range
from neuroevo.optim.genetic import GeneticOptimizer


def cap_fitness(fitness, k):
    """Eq. (1): a fitness at or above ``k`` times the population's mean becomes ``k * mean``.

    The mean is that of the raw fitness of the current population. Returns the capped fitness
    and the number of individuals it lowered.
    """
    threshold = k * fitness.mean()
    return torch.minimum(fitness, threshold), (fitness > threshold).sum()


def next_mutation_probability(pm, stagnation, *, pm0, pm_low, k1, n_reset):
    """Eq. (2): the mutation probability of the next generation, and the updated stagnation.

    ``stagnation`` counts the consecutive generations in which the fittest string stayed the
    same. When it reaches ``n_reset``, pm resets to ``pm0`` and the count starts again;
    otherwise pm decays by ``k1`` unless that would take it to ``pm_low`` or below, in which
    case it stays: as printed, pm then rests at the last value of the decay above
    ``pm_low / k1``, never below ``pm_low``.
    """
    if stagnation >= n_reset:
        return pm0, 0
    if pm * k1 <= pm_low:
        return pm, stagnation
    return pm * k1, stagnation


class MGAOptimizer(GeneticOptimizer):
    """The modified GA: the simple GA plus fitness capping, adaptive mutation and elitism.

    Each ``step(fitness)``: caps the fitness by eq. (1) for selection only; updates the mutation
    probability by eq. (2) (``pm0`` breeds the first generation); keeps the ``elitism`` fittest
    strings by raw fitness unchanged; fills the rest by roulette selection on the capped
    fitness, one-point crossover with probability ``pc`` and mutation with the current pm
    (bit flip for binary genes; a uniform number in ``[-mutation_scale, mutation_scale]``
    added, then clamped to ``bounds``, for real genes). The current pm is ``optimizer.pm``.

    Args (names and recommended ranges from the paper's section 3):
        params: a population tensor ``(P, ...)`` or an iterable of them (or param-group dicts).
        pc: crossover probability in [0, 1].
        pm0: the reset mutation probability, in (0, 1] (recommended [0.5, 1]).
        pm_low: the floor of the decay, in [0, pm0] (recommended [0, 0.1]).
        k: the capping factor of eq. (1), >= 1 (recommended [1, 10]).
        k1: the decay factor of eq. (2), in (0, 1] (recommended [0.8, 1]).
        n_reset: generations of an unchanged fittest string before pm resets, >= 1
            (recommended [1, 100]).
        mutation: ``"gene"`` (default: every gene independently with probability pm, as the
            network recipes use) or ``"string"`` (a string mutates at one uniform gene with
            probability pm: the reading under which the paper's pm0 = 1.0 for 37-bit strings
            makes sense, as the identification recipe uses).
        mutation_scale: half-width of the uniform real-gene mutation, finite > 0 (the paper
            leaves it open; default 1.0, 5% of its weight range [-10, 10], as the recipes use).
        bounds: ``(lo, hi)`` for real genes (the paper: (-10, 10)), or None for unbounded.
        elitism: number of fittest strings copied unchanged, in [0, P - 1]; 1 by default.
        generator: the ``torch.Generator`` all randomness comes from (on the population's
            device); by default one seeded from torch's global generator.
    """

    population_keys = GeneticOptimizer.population_keys + ("pm0", "pm_low", "k", "k1", "n_reset")

    def __init__(self, params, *, pc=0.8, pm0=0.5, pm_low=0.03, k=2.5, k1=0.9, n_reset=5,
                 mutation="gene", mutation_scale=1.0, bounds=None, elitism=1, generator=None):
        defaults = dict(pc=pc, pm0=pm0, pm_low=pm_low, k=k, k1=k1, n_reset=n_reset,
                        mutation=mutation, mutation_scale=mutation_scale, bounds=bounds,
                        elitism=elitism)
        super().__init__(params, defaults, generator)
        self.pm = float(pm0)

    def check_group(self, group):
        super().check_group(group)
        group["pm0"] = check_range("pm0", group["pm0"], 0, 1, lo_open=True)
        group["pm_low"] = check_range("pm_low", group["pm_low"], 0, group["pm0"])
        group["k"] = check_range("k", group["k"], 1)
        group["k1"] = check_range("k1", group["k1"], 0, 1, lo_open=True)
        check_count("n_reset", group["n_reset"], 1, 2**62)

    @torch.no_grad()
    def step(self, fitness):
        """Replace the population by the next generation; ``fitness`` is ``(P,)`` or a closure."""
        fitness = self._fitness(fitness)
        group = self.param_groups[0]
        capped, n_capped = cap_fitness(fitness, group["k"])
        _, best_changed = self._track_best(fitness)
        if self.generation > 0:
            self.pm, self.stagnation = next_mutation_probability(
                self.pm, self.stagnation, pm0=group["pm0"], pm_low=group["pm_low"], k1=group["k1"],
                n_reset=group["n_reset"])
        return self._next_generation(fitness, capped, self.pm, n_capped, best_changed)

    def _algorithm_state(self):
        return dict(super()._algorithm_state(), pm=self.pm)

    def _check_algorithm_state(self, state):
        super()._check_algorithm_state(state)
        check_range("pm", state["pm"], 0, 1)  # a probability; pm0 and pm_low may change at a load

    def _load_algorithm_state(self, state):
        super()._load_algorithm_state(state)
        self.pm = float(state["pm"])
