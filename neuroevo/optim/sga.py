"""The simple genetic algorithm of the paper's section 2."""
import torch

from neuroevo.optim.base import check_range
from neuroevo.optim.genetic import GeneticOptimizer


class SGAOptimizer(GeneticOptimizer):
    """Simple GA: fitness-proportional reproduction, one-point crossover, fixed-rate mutation.

    Each ``step(fitness)`` draws ``P - elitism`` parents by roulette on the raw fitness, crosses
    consecutive pairs with probability ``pc`` at one uniform site, mutates with probability
    ``pm`` (bit flip for binary genes; a uniform number in ``[-mutation_scale, mutation_scale]``
    added, then clamped to ``bounds``, for real genes), and keeps the ``elitism`` fittest strings
    unchanged (none by default: the plain simple GA).

    Args:
        params: a population tensor ``(P, ...)`` or an iterable of them (or param-group dicts).
        pc: crossover probability in [0, 1].
        pm: mutation probability in [0, 1], per gene or per string (see ``mutation``).
        mutation: ``"gene"`` (default, the textbook simple GA: every gene independently) or
            ``"string"`` (a string mutates at one uniform gene with probability ``pm``).
        mutation_scale: half-width of the uniform real-gene mutation, finite > 0 (default 1.0,
            5% of the paper's weight range [-10, 10], as the real-genome recipes use).
        bounds: ``(lo, hi)`` for real genes, or None for unbounded.
        elitism: number of fittest strings copied unchanged, in [0, P - 1].
        generator: the ``torch.Generator`` all randomness comes from (on the population's
            device); by default one seeded from torch's global generator.
    """

    population_keys = GeneticOptimizer.population_keys + ("pm",)

    def __init__(self, params, *, pc=0.8, pm=0.01, mutation="gene", mutation_scale=1.0,
                 bounds=None, elitism=0, generator=None):
        defaults = dict(pc=pc, pm=pm, mutation=mutation, mutation_scale=mutation_scale,
                        bounds=bounds, elitism=elitism)
        super().__init__(params, defaults, generator)

    def check_group(self, group):
        super().check_group(group)
        group["pm"] = check_range("pm", group["pm"], 0, 1)

    @torch.no_grad()
    def step(self, fitness):
        """Replace the population by the next generation; ``fitness`` is ``(P,)`` or a closure."""
        fitness = self._fitness(fitness)
        _, best_changed = self._track_best(fitness)
        return self._next_generation(fitness, fitness, self.param_groups[0]["pm"], 0, best_changed)
