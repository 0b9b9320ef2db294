"""The task protocol (neuroevo/tasks/protocol.py): what a task must implement, the defaults of
what it may leave out, and that every registered task declares one of the two base classes."""
import pytest
import torch

from neuroevo.tasks import TASKS, StatefulTask, Task


class Sphere(Task):
    """A task with nothing but the required parts: fitness and summary."""

    n_genes = 3

    def fitness(self, population):
        return 1 / (1 + (population.double() ** 2).sum(1))

    def summary(self, genome):
        return {"norm": float(genome.norm())}


def test_a_task_needs_only_fitness_and_summary_and_gets_the_rest_by_default():
    task = Sphere()
    genome = torch.ones(3)
    assert not task.has_success_test and task.solved(genome, 1.0) is False
    assert task.metrics(genome) == {} and task.figures(genome, []) == {}
    assert task.state_dict() == {} and task.memory_estimate(10) == 8 * 4 * 10 * 3
    task.start(0, None)
    task.start(0, {})  # a stateless task's checkpointed state
    with pytest.raises(ValueError, match="keeps no state"):
        task.start(0, {"count": 1})


def test_a_task_without_fitness_or_a_stateful_task_without_its_state_cannot_be_built():
    class NoFitness(Task):
        def summary(self, genome):
            return {}

    class NoState(StatefulTask, Sphere):
        def merit(self, genome):
            return 0.0

    with pytest.raises(TypeError, match="fitness"):
        NoFitness()
    with pytest.raises(TypeError, match="policy_state"):
        NoState()


def test_every_registered_task_declares_its_protocol():
    assert all(issubclass(cls, Task) for cls in TASKS.values())
    assert {name for name, cls in TASKS.items() if issubclass(cls, StatefulTask)} == {"gymnasium"}
    assert {name for name, cls in TASKS.items() if cls.has_success_test} == {"cart_pole", "gymnasium"}
