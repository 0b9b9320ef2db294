"""What several test modules share.

The suite runs the rollouts uncompiled (NEUROEVO_COMPILE=0, inherited by the command-line runs it
starts): compiling a kernel takes tens of seconds, and the tasks' compiled default falls back to
exactly the eager arithmetic. The compiled rollout's tests ask for the compiler themselves
(`compile=True`).
"""
import json
import os

import pytest
import torch

os.environ.setdefault("NEUROEVO_COMPILE", "0")


def run_outcome(folder):
    """What a run folder ended with, wall time aside: (summary, population, history)."""
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("wall_time_s")
    checkpoint = torch.load(folder / "checkpoint.pt", weights_only=True)
    return summary, checkpoint["population"], checkpoint["history"]


@pytest.fixture
def same_end():
    """A check that two run folders ended the same: summary, final population and history,
    to the bit (wall time aside)."""
    def check(folder, reference):
        ours, theirs = run_outcome(folder), run_outcome(reference)
        assert ours[0] == theirs[0] and torch.equal(ours[1], theirs[1]) and ours[2] == theirs[2]
    return check


@pytest.fixture
def outcome():
    """`run_outcome`: what a run folder ended with."""
    return run_outcome


class Killed(Exception):
    """A run's process dying in the middle of a generation."""


def die_in_evaluation(run, n, patch):
    """Make the ``n``-th fitness evaluation of ``run``'s task (counted from 1) raise `Killed`,
    as if the process died there (``patch``: a pytest monkeypatch)."""
    fitness, calls = run.setup.task.fitness, []

    def dies(population):
        calls.append(1)
        if len(calls) == n:
            raise Killed
        return fitness(population)

    patch.setattr(run.setup.task, "fitness", dies)


@pytest.fixture
def kill_in_generation(monkeypatch):
    """``kill(run, n)``: `die_in_evaluation`; returns the exception class to expect."""
    def kill(run, n):
        die_in_evaluation(run, n, monkeypatch)
        return Killed
    return kill


def pytest_collection_modifyitems(items):
    """The slow tests first: the workers (pytest-xdist) then share out the short ones at the
    end instead of one waiting for the other's last notebook or launch."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
