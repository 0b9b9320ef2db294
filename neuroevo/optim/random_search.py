"""Random search, the reference with no learning, and the ask/evaluate/tell base it shares with
CMA-ES (`neuroevo.optim.cmaes`).

Both are shaped like the genetic optimizers (`neuroevo.optim.base`): the first argument is a
``(P, ...)`` tensor or an iterable of them (row ``i`` of every tensor, flattened and laid end to
end, is individual ``i``); ``step(fitness)`` takes the current population's fitness (to
MAXIMIZE, a ``(P,)`` tensor or a closure returning one), hands it to the algorithm (the
"tell") and overwrites the population in place with the next one to evaluate (the "ask"),
returning the same `GenerationStats` as the genetic optimizers; ``best_string`` is the
evaluated population's fittest string. ``state_dict()`` holds only tensors and plain Python
values (``torch.load(..., weights_only=True)``) and a loaded one continues exactly.
"""
import torch

from neuroevo.optim.base import GenerationStats
from neuroevo.genomes import check_bounds


class SamplingOptimizer(torch.optim.Optimizer):
    """Base class: a population replaced every step by ``ask()``, ``(P, n)`` float64 rows, after
    ``tell(fitness)``. Subclasses implement both (``_ask`` also at construction, for the first
    population where the algorithm chooses it) and ``_algorithm_state`` / ``_load_algorithm_state``.

    ``pm`` in the statistics is 1.0: every gene of every string is drawn anew.
    """

    accepts_fitness_values = True  # step takes values computed elsewhere (neuroevo.study)
    pm = 1.0

    def __init__(self, params, defaults, generator=None):
        params = [params] if isinstance(params, torch.Tensor) else list(params)
        super().__init__(params, defaults)
        tensors = self.tensors()
        if any(p.ndim == 0 or not p.is_floating_point() for p in tensors):
            raise ValueError("every population tensor must be floating with a leading population dimension")
        self.population_size, self.device = tensors[0].shape[0], tensors[0].device
        if any(p.shape[0] != self.population_size or p.device != self.device for p in tensors):
            raise ValueError(f"all population tensors must share the leading dimension P = "
                             f"{self.population_size} and the device {self.device}")
        if self.population_size < 2:
            raise ValueError(f"the population needs at least 2 individuals, got {self.population_size}")
        if any({k: v for k, v in g.items() if k != "params"} != self.defaults for g in self.param_groups):
            raise ValueError(f"{type(self).__name__} acts on whole strings: every param group needs "
                             "the same hyperparameters")
        if generator is None:  # drawn from the global generator, so torch.manual_seed repeats a run
            generator = torch.Generator(self.device).manual_seed(int(torch.randint(2**62, (1,))))
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got {generator!r}")
        self.generator, self.generation, self.best_string = generator, 0, None
        self.n_genes = sum(p[0].numel() for p in tensors)

    def tensors(self):
        return [p for group in self.param_groups for p in group["params"]]

    def _flat(self):
        """The population as ``(P, n_genes)`` float64 rows."""
        return torch.cat([p.detach().reshape(self.population_size, -1).double() for p in self.tensors()], 1)

    def _write(self, rows):
        """Overwrite the population in place with ``(P, n_genes)`` rows."""
        rows = torch.as_tensor(rows, dtype=torch.float64)
        start = 0
        for p in self.tensors():
            width = p[0].numel()
            p.copy_(rows[:, start:start + width].reshape(p.shape))
            start += width

    def _checked_fitness(self, fitness):
        if callable(fitness):
            fitness = fitness()
        if not isinstance(fitness, torch.Tensor) or fitness.shape != (self.population_size,):
            raise ValueError(f"fitness must be a tensor of shape ({self.population_size},), one value "
                             f"per individual, got {getattr(fitness, 'shape', type(fitness).__name__)}")
        fitness = fitness.detach().to("cpu", torch.float64)
        if not bool(torch.isfinite(fitness).all()):
            raise ValueError(f"fitness has non-finite values (individuals "
                             f"{(~torch.isfinite(fitness)).nonzero().flatten()[:5].tolist()})")
        return fitness

    @torch.no_grad()
    def step(self, fitness):
        """Tell the algorithm the population's fitness and write the next population in place."""
        fitness = self._checked_fitness(fitness)
        index = int(torch.argmax(fitness))
        best = [p[index].clone() for p in self.tensors()]
        changed = self.best_string is None or not all(map(torch.equal, best, self.best_string))
        self.best_string = best
        self._tell(fitness)
        self._write(self._ask())
        stats = GenerationStats(self.generation, float(fitness.max()), float(fitness.mean()), 0,
                                self.pm, changed, index)
        self.generation += 1
        return stats

    def state_dict(self):
        """Hyperparameters, counters, the last fittest string, the algorithm's state and the
        generator state. Like ``torch.optim``, the population itself is not included."""
        groups = [{k: v for k, v in g.items() if k != "params"} for g in self.param_groups]
        state = {"generation": self.generation, "best_string": self.best_string,
                 **self._algorithm_state()}
        return {"state": state, "param_groups": groups, "generator": self.generator.get_state()}

    def load_state_dict(self, state_dict):
        """Restore a ``state_dict()``: its hyperparameters replace this optimizer's."""
        saved = state_dict["param_groups"]
        if len(saved) != len(self.param_groups):
            raise ValueError("the state dict's param groups do not match this optimizer's")
        self.defaults.update(saved[0])
        for group in self.param_groups:
            group.update(saved[0])
        state = state_dict["state"]
        self.generation = int(state["generation"])
        best = state["best_string"]
        self.best_string = None if best is None else [b.to(self.device) for b in best]
        self.generator.set_state(state_dict["generator"])
        self._load_algorithm_state(state)

    def _ask(self):
        raise NotImplementedError

    def _tell(self, fitness):
        raise NotImplementedError

    def _algorithm_state(self):
        return {}

    def _load_algorithm_state(self, state):
        """Restore what ``_algorithm_state`` saved."""


def checked_range(name, value):
    """``(lo, hi)`` as a tuple of floats, or ``ValueError`` naming ``name``."""
    try:
        return check_bounds(value)
    except ValueError:
        raise ValueError(f"{name} must be a pair (lo, hi) of finite numbers with lo < hi, "
                         f"got {value!r}") from None


class RandomSearchOptimizer(SamplingOptimizer):
    """Random search: every generation a fresh population drawn uniformly in ``init_range``, the
    distribution the other optimizers start from; nothing is learned. Its statistics measure how
    often the network family solves a task by chance.

    Args:
        params: a population tensor ``(P, ...)`` or an iterable of them; its values are the
            first generation (drawn by the caller from the same distribution).
        init_range: ``(lo, hi)``, every gene uniform in it (the run layer passes the recipe's
            ``population.init_range``).
        generator: the ``torch.Generator`` the draws come from.
    """

    def __init__(self, params, *, init_range=None, generator=None):
        if init_range is None:
            raise ValueError("init_range is required: the (lo, hi) of the initial weights")
        super().__init__(params, dict(init_range=checked_range("init_range", init_range)), generator)

    def _tell(self, fitness):
        pass

    def _ask(self):
        lo, hi = self.defaults["init_range"]
        u = torch.rand(self.population_size, self.n_genes, generator=self.generator,
                       dtype=torch.float64, device=self.generator.device)
        return lo + (hi - lo) * u.cpu()
