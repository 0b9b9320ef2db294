"""ASAGA, the paper's comparison baseline (its reference [5]), reconstructed: an adaptive GA whose
offspring replace their parents by simulated-annealing (Metropolis) acceptance."""
import math

import torch

from neuroevo.optim.base import MAX_COUNT, GenerationStats, check_count, check_positive, check_range
from neuroevo.optim.genetic import GeneticOptimizer
from neuroevo.optim.operators import mutate, mutation_mask, one_point_crossover, roulette_select


def adaptive_probability(f, f_max, f_mean, high, low):
    """Srinivas and Patnaik's (1994) fitness-dependent probability, for each value of ``f``.

    At or below the population mean ``f_mean`` the probability is ``high``; above it, it falls
    linearly to ``low`` at the population maximum ``f_max``:
    ``low + (high - low) * min(1, (f_max - f) / (f_max - f_mean))``. With ``low = 0`` this is
    their rule with ``k1 = k3 = high`` (crossover, ``f`` the fitter parent's fitness) or
    ``k2 = k4 = high`` (mutation, ``f`` the fitness of the string mutated). When every
    individual has the same fitness (``f_max == f_mean``) nothing is protected: ``high``.
    """
    f, f_max, f_mean = (torch.as_tensor(x, dtype=torch.float64) for x in (f, f_max, f_mean))
    span = f_max - f_mean
    ratio = torch.where(span > 0, (f_max - f) / torch.where(span > 0, span, 1.0), 1.0)
    return low + (high - low) * ratio.clamp(0.0, 1.0)


def metropolis_accept(parent_fitness, child_fitness, temperature, generator):
    """Which children replace their parents: a bool tensor, one entry per child.

    A child at least as fit as its parent is always accepted; a worse one with probability
    ``exp(-(parent - child) / temperature)`` (the Metropolis rule, fitness maximized). One
    uniform number is drawn per child whatever the outcome, so the generator advances the same
    way every generation.
    """
    delta = parent_fitness - child_fitness
    u = torch.rand(delta.shape, generator=generator, dtype=delta.dtype, device=delta.device)
    return (delta <= 0) | (u < torch.exp(-delta / temperature))


class ASAGAOptimizer(GeneticOptimizer):
    """Adaptive simulated-annealing GA: a RECONSTRUCTION of Jeong and Lee's ASAGA.

    The paper compares MGA with ASAGA (I.-K. Jeong and J.-J. Lee, "Adaptive simulated annealing
    genetic algorithm for system identification", Engineering Applications of Artificial
    Intelligence 9(5), 1996, 523-532) but does not state its rules, and that article's text was
    not available here. This class is built from the two ideas the name states, and is not a
    verified copy of Jeong and Lee's algorithm:

    1. Adaptive crossover and mutation probabilities after M. Srinivas and L. M. Patnaik,
       "Adaptive probabilities of crossover and mutation in genetic algorithms", IEEE Trans.
       Systems, Man and Cybernetics 24(4), 1994, 656-667 (``adaptive_probability``): a pair's
       pc depends on its fitter parent's fitness, a string's pm on its fitness, relative to the
       population's maximum and mean; sub-average strings get ``pc`` and ``pm``, the fittest
       ``pc_low`` and ``pm_low``. Their recommended values are the defaults (k1 = k3 = 1.0,
       k2 = k4 = 0.5; probabilities falling to 0 at the maximum, with a small default mutation
       rate, 0.005, so that the fittest strings are not frozen).
    2. Simulated-annealing acceptance of offspring against their parents
       (``metropolis_accept``): a child replaces its parent if at least as fit, else with
       probability ``exp(-(f_parent - f_child) / T)``; T starts at ``t0`` and is multiplied by
       ``cooling`` after every generation. Offspring competing with their own parents under a
       Boltzmann/Metropolis trial is the scheme of Mahfoud and Goldberg's parallel recombinative
       simulated annealing (Parallel Computing 21(1), 1995).

    Choices made where those sources are silent:

    - Parents are drawn by roulette on the raw fitness (the paper's simple GA) and crossed in
      consecutive pairs at one uniform site; child ``a`` of a pair carries the first parent's
      head and competes with it, child ``b`` with the second parent.
    - A child's pm uses the fitness of the parent it competes with (its own fitness is not known
      before it is mutated).
    - pc and pm fall linearly to ``pc_low`` / ``pm_low`` at the maximum (Srinivas and Patnaik:
      to 0); a population of equal fitness gets ``pc`` and ``pm``.
    - Ties are accepted. T is in fitness units: choose ``t0`` against typical fitness
      differences. The first generation uses ``t0``.
    - ``elitism`` (default 1) copies the fittest strings unchanged, as Srinivas and Patnaik's
      pc = pm = 0 at the maximum protects the best string.
    - ``mutation`` is per gene by default, as in Srinivas and Patnaik (per bit).

    Cost: the paper notes ASAGA "has more computational burden than ordinary simple GA". Each
    ``step(closure)`` calls the closure twice: once on the current population, then, after the
    optimizer has written the offspring into the population tensors, once on the offspring
    (elites included, as the closure evaluates whole tensors); it then writes the accepted
    population. ``optimizer.evaluations`` counts the individuals evaluated (2 P a step), so
    comparisons can charge ASAGA for it. A plain fitness tensor is refused (``TypeError``). If
    anything fails once the step has begun to change state (the second evaluation included),
    the population, the generator and every counter are restored: a step happens whole or not
    at all.

    Args:
        params: a population tensor ``(P, ...)`` or an iterable of them (or param-group dicts).
        pc: crossover probability of pairs whose fitter parent is at or below the mean, [0, 1].
        pc_low: crossover probability of pairs holding the fittest string, in [0, pc].
        pm: mutation probability of strings at or below the mean, in [0, 1].
        pm_low: mutation probability of the fittest strings, in [0, pm].
        t0: initial temperature, finite > 0, in fitness units.
        cooling: factor applied to the temperature every generation, in (0, 1].
        mutation: ``"gene"`` (default; every gene independently with the string's pm) or
            ``"string"`` (a string mutates at one uniform gene with its pm).
        mutation_scale: half-width of the uniform real-gene mutation, finite > 0 (default 1.0,
            5% of the paper's weight range [-10, 10], as the real-genome recipes use).
        bounds: ``(lo, hi)`` for real genes, or None for unbounded.
        elitism: number of fittest strings copied unchanged, in [0, P - 1]; 1 by default.
        generator: the ``torch.Generator`` all randomness comes from (on the population's
            device); by default one seeded from torch's global generator.

    After each step: ``temperature`` (the one the next step uses), ``pc`` and ``pm`` (the means
    applied), ``acceptance_rate`` (fraction of offspring accepted) and ``evaluations``.
    """

    population_keys = GeneticOptimizer.population_keys + ("pc_low", "pm", "pm_low", "t0", "cooling")
    accepts_fitness_values = False  # it evaluates its offspring inside step

    def __init__(self, params, *, pc=1.0, pc_low=0.0, pm=0.5, pm_low=0.005, t0=1.0, cooling=0.95,
                 mutation="gene", mutation_scale=1.0, bounds=None, elitism=1, generator=None):
        defaults = dict(pc=pc, pc_low=pc_low, pm=pm, pm_low=pm_low, t0=t0, cooling=cooling,
                        mutation=mutation, mutation_scale=mutation_scale, bounds=bounds,
                        elitism=elitism)
        super().__init__(params, defaults, generator)
        self.temperature = float(t0)
        self.evaluations = 0
        self.pc = self.pm = self.acceptance_rate = math.nan

    def check_group(self, group):
        super().check_group(group)
        group["pc_low"] = check_range("pc_low", group["pc_low"], 0, group["pc"])
        group["pm"] = check_range("pm", group["pm"], 0, 1)
        group["pm_low"] = check_range("pm_low", group["pm_low"], 0, group["pm"])
        group["t0"] = check_positive("t0", group["t0"])
        group["cooling"] = check_range("cooling", group["cooling"], 0, 1, lo_open=True)

    def _write_strings(self, pieces, rows):
        for (param, _, _), row in zip(pieces, rows):
            param.copy_(row.view_as(param))

    def _offspring(self, fitness, current):
        """Breed ``P - elitism`` children from the current strings ``current`` (one tensor a piece).

        Returns the children, the row of the parent each competes with, and the pc of each pair
        and pm of each child applied.
        """
        group = self.param_groups[0]
        n = self.population_size - group["elitism"]
        f_max, f_mean = fitness.max(), fitness.mean()
        # Roulette parents in consecutive pairs; child k carries the head of, and competes with,
        # parent parents[k].
        parents = roulette_select(fitness, 2 * ((n + 1) // 2), self.generator)
        first, second, own = parents[0::2], parents[1::2], parents[:n]
        pc = adaptive_probability(torch.maximum(fitness[first], fitness[second]), f_max, f_mean,
                                  group["pc"], group["pc_low"])
        heads, tails = one_point_crossover([c[first] for c in current],
                                           [c[second] for c in current], pc.to(torch.float32),
                                           self.generator)
        pm = adaptive_probability(fitness[own], f_max, f_mean, group["pm"], group["pm_low"])
        per_string = group["mutation"] == "string"
        widths = [c.shape[1] for c in current]
        hits = mutation_mask(n, sum(widths), (pm if per_string else pm[:, None]).to(torch.float32),
                             per_string, self.generator, self.device).split(widths, dim=1)
        groups = [g for _, _, g in self._pieces()]
        children = [mutate(torch.stack((ca, cb), dim=1).flatten(0, 1)[:n], hit, self.generator,
                           scale=g["mutation_scale"], bounds=g["bounds"])
                    for g, ca, cb, hit in zip(groups, heads, tails, hits)]
        return children, own, pc, pm

    @torch.no_grad()
    def step(self, closure):
        """Evaluate, breed, evaluate the offspring, accept; ``closure`` evaluates the population."""
        if not callable(closure):
            raise TypeError("ASAGAOptimizer.step needs a closure that evaluates the current "
                            "population tensors, not a fitness tensor: it writes the offspring "
                            "into them and calls the closure again to judge them against their "
                            f"parents (got {type(closure).__name__})")
        fitness = self._fitness(closure)
        pieces = self._pieces()
        current = [flat.clone() for _, flat, _ in pieces]
        saved = self.generator.get_state(), self.stagnation, self.best_string
        try:
            _, best_changed = self._track_best(fitness)
            n_elite = self.param_groups[0]["elitism"]
            elite = torch.argsort(fitness, descending=True, stable=True)[:n_elite]
            children, own, pc, pm = self._offspring(fitness, current)
            self._write_strings(pieces, [torch.cat((c[elite], child)) for c, child in zip(current, children)])
            child_fitness = self._fitness(closure)[len(elite):]
            accept = metropolis_accept(fitness[own], child_fitness, self.temperature, self.generator)
        except BaseException:  # leave the optimizer and the population as they were
            self._write_strings(pieces, current)
            rng_state, self.stagnation, self.best_string = saved
            self.generator.set_state(rng_state)
            raise
        self._write_strings(pieces, [torch.cat((c[elite], torch.where(accept[:, None], child, c[own])))
                             for c, child in zip(current, children)])

        stats = GenerationStats(self.generation, float(fitness.max()), float(fitness.mean()), 0,
                                float(pm.mean()), best_changed, int(torch.argmax(fitness)))
        self.pc, self.pm = float(pc.mean()), float(pm.mean())
        self.acceptance_rate = float(accept.double().mean())
        self.temperature *= self.param_groups[0]["cooling"]
        self.evaluations += 2 * self.population_size
        self.generation += 1
        return stats

    def _algorithm_state(self):
        return dict(super()._algorithm_state(), temperature=self.temperature,
                    evaluations=self.evaluations, pc=self.pc, pm=self.pm,
                    acceptance_rate=self.acceptance_rate)

    def _check_algorithm_state(self, state):
        super()._check_algorithm_state(state)
        # >= 0, not > 0: cooling below 1 takes the temperature to 0.0 after some thousands of
        # generations, and the Metropolis rule then accepts no worse child
        check_range("temperature", state["temperature"], 0, math.inf, hi_open=True)
        check_count("evaluations", state["evaluations"], 0, MAX_COUNT)
        for key in ("pc", "pm", "acceptance_rate"):  # the means the last step applied
            value = state[key]
            if state["generation"] > 0:
                check_range(key, value, 0, 1)
            elif not (isinstance(value, float) and math.isnan(value)):
                raise ValueError(f"{key} must be NaN before the first step, which applies the "
                                 f"first one, got {value!r}")

    def _load_algorithm_state(self, state):
        super()._load_algorithm_state(state)
        self.temperature = float(state["temperature"])
        self.evaluations = state["evaluations"]
        self.pc, self.pm = float(state["pc"]), float(state["pm"])
        self.acceptance_rate = float(state["acceptance_rate"])
