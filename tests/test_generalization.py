"""The 625-state generalization test of Gruau et al. (1996) and NEAT (2002)."""
import itertools

import pytest
import torch

from neuroevo.rollouts import engine
from neuroevo.tasks.generalization import GRID_STEPS, generalization_passes, generalization_score, \
    generalization_states
from neuroevo.tasks.cart_pole import CartPoleTask
from plant_checks import stabilizer


def neat_grid():
    """NEAT's pole2_epoch loops, its literals as printed (statevals x 4.32 - 2.16, ...)."""
    statevals = [0.05, 0.25, 0.5, 0.75, 0.95]
    rows = []
    for s0, s1, s2, s3 in itertools.product(statevals, repeat=4):
        rows.append([s0 * 4.32 - 2.16, s1 * 2.70 - 1.35, s2 * 0.12566304 - 0.06283152,
                     s3 * 0.30019504 - 0.15009752, 0.0, 0.0])
    return torch.tensor(rows, dtype=torch.float64)


def test_the_grid_is_the_literatures_625_states():
    states = generalization_states()
    assert states.shape == (625, 6) and len(set(map(tuple, states.tolist()))) == 625
    torch.testing.assert_close(states, neat_grid(), rtol=0, atol=1e-15)
    for i, half in enumerate((2.16, 1.35, 0.06283152, 0.15009752)):
        values = sorted(set(states[:, i].tolist()))
        assert len(values) == 5 and values[2] == 0.0
        torch.testing.assert_close(torch.tensor(values[3:]), torch.tensor([0.5 * half, 0.9 * half]),
                                   rtol=1e-12, atol=1e-15)
    assert torch.equal(states[:, 4:], torch.zeros(625, 2, dtype=torch.float64))  # short pole upright, at rest
    assert states[0, 0] < 0 and states[1, 0] == states[0, 0] and states[1, 3] > states[0, 3]
    assert generalization_states(4).shape == (625, 4)
    with pytest.raises(ValueError, match="n_state"):
        generalization_states(3)


def test_the_score_counts_the_grid_states_balanced_for_1000_steps(monkeypatch):
    """The passes mark, and the score counts, the grid states whose rollout reaches 1,000
    steps: checked with a stand-in rollout (steps = 1000 where x > 0, else 999), which also sees
    the task's grid states and the genome once a row, as the task's full-state weights."""
    task = CartPoleTask(poles=2, observation="positions")
    genome = torch.rand(task.n_genes)
    seen = {}

    def rollout(plant, network, weights, states, n_steps):
        seen.update(weights=weights, states=states, n_steps=n_steps)
        return torch.where(states[:, 0] > 0, 1000, 999)

    monkeypatch.setattr(engine, "balance_steps_compiled", rollout)
    assert generalization_score(task, genome) == 250  # 2 of the 5 x values are positive
    assert torch.equal(generalization_passes(task, genome), generalization_states()[:, 0] > 0)
    assert seen["n_steps"] == GRID_STEPS and torch.equal(seen["states"], generalization_states(6, torch.float32))
    assert torch.equal(seen["weights"], task.full_weights(genome.unsqueeze(0)).expand(625, -1))


@pytest.mark.slow  # 625 rollouts of 1,000 steps, eagerly
def test_a_stabilizer_generalizes_on_the_single_pole(monkeypatch):
    """A real eager rollout of the 625 states: a linear stabilizer of the paper's single pole
    balances most of them (measured 553) but not all."""
    monkeypatch.setenv(engine.COMPILE_ENV, "0")
    score = generalization_score(CartPoleTask(poles=1), stabilizer(dtype=torch.float32))
    assert 200 <= score < 625
