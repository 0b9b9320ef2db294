"""Random search, the reference with no learning: every generation a fresh population."""
import torch

from neuroevo.genomes import check_bounds
from neuroevo.optim.base import SamplingOptimizer


class RandomSearchOptimizer(SamplingOptimizer):
    """Random search: every generation a fresh population drawn uniformly in ``init_range``, the
    distribution the other optimizers start from; nothing is learned. Its statistics measure how
    often the network family solves a task by chance.

    Args:
        params: a population tensor ``(P, ...)`` or an iterable of them; its values are the
            first generation (drawn by the caller from the same distribution).
        init_range: ``(lo, hi)``, every gene uniform in it (the run layer passes the recipe's
            ``population.init_range``); required.
        generator: the ``torch.Generator`` the draws come from (on the population's device).
    """

    def __init__(self, params, *, init_range=None, generator=None):
        super().__init__(params, dict(init_range=init_range), generator)

    def check_group(self, group):
        if group["init_range"] is None:
            raise ValueError("init_range is required: the (lo, hi) of the initial weights")
        group["init_range"] = check_bounds(group["init_range"], "init_range")

    def _tell(self, fitness):
        pass

    def _ask(self):
        lo, hi = self.param_groups[0]["init_range"]
        u = torch.rand(self.population_size, self.n_genes, generator=self.generator,
                       dtype=torch.float64, device=self.device)
        return lo + (hi - lo) * u
