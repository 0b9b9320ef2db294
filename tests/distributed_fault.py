"""``neuroevo run`` whose task fitness raises on one rank, for tests/test_distributed.py::

    torchrun --nproc_per_node=N tests/distributed_fault.py RANK CALL run RECIPE ...

On rank RANK the CALL-th evaluation of the task's fitness (counted from 1) raises
``PlantFailure``, as a diverging plant would; every other evaluation is the task's own.
"""
import os
import sys

from neuroevo import cli
from neuroevo.tasks import TASKS


class PlantFailure(RuntimeError):
    pass


def failing(fitness, rank, call):
    calls = []

    def fitness_that_fails(task, population):
        calls.append(1)
        if int(os.environ["RANK"]) == rank and len(calls) == call:
            raise PlantFailure(f"the plant diverged on purpose (evaluation {call})")
        return fitness(task, population)

    return fitness_that_fails


if __name__ == "__main__":
    rank, call, *argv = sys.argv[1:]
    for task_cls in TASKS.values():
        task_cls.fitness = failing(task_cls.fitness, int(rank), int(call))
    sys.exit(cli.main(argv))
