"""A user's task: steer a vector of genes to a target point (tests/test_user_task.py)."""
from dataclasses import dataclass

import torch

from neuroevo.recipe import check_settings, setting
from neuroevo.tasks import Task


@dataclass
class TargetTask(Task):
    """Fitness ``1 / (1 + |x - target|^2)`` of a string x of ``size`` real genes; solved when
    the best fitness reaches ``threshold``."""

    size: int = setting(5, 1, 1000)
    target: float = setting(0.5, -10, 10)
    threshold: float = setting(0.99, 0, 1, hi_open=True)

    genome = "real"
    dtype, torch_dtype = "float32", torch.float32
    has_success_test = True

    def __post_init__(self):
        check_settings(self)
        self.n_genes = self.size

    def fitness(self, population):
        return 1 / (1 + ((population.double() - self.target) ** 2).sum(1))

    def solved(self, genome, best_fitness):
        return best_fitness >= self.threshold

    def metrics(self, genome):
        return {"distance": float((genome.double() - self.target).norm())}

    def summary(self, genome):
        return self.metrics(genome)


class NotATask:
    """A class that does not subclass neuroevo.tasks.Task."""


@dataclass
class NoFitness(Task):
    """A Task subclass that leaves fitness out."""

    def summary(self, genome):
        return {}
