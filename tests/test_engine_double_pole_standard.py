"""neuroevo.rollouts.engine on the standard double pole (friction, two RK4 steps per action): the
compiled rollout of the plant's own step against the eager one."""
import math

import pytest
import torch

from neuroevo.controllers import BatchedMLP
from neuroevo.rollouts.engine import RolloutStats, balance_steps_compiled
from neuroevo.rollouts.eager import balance_steps
from plants import DoublePole

STANDARD = dict(mu_c=0.0005, mu_p=0.000002, substeps=2, angle_limit=math.radians(36.0))


@pytest.mark.slow  # compiles
def test_compiled_rollout_equals_the_eager_one_on_moderate_weights():
    """Weights uniform in [-1, 1] (moderate gains: the closed loop does not amplify
    round-off), random start states, float64: identical failure steps, states within
    round-off. A small kernel (3 hidden units, 1 action a call: 2 RK4 steps, 8 derivative
    evaluations) so that it compiles fast."""
    plant = DoublePole(integrator="rk4", **STANDARD)
    network = BatchedMLP(6, 3, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(0)
    genomes = torch.rand(64, network.n_weights, generator=generator, dtype=torch.float64) * 2 - 1
    state0 = (torch.rand(64, 6, generator=generator, dtype=torch.float64) - 0.5) * 0.2
    expected = balance_steps(plant, lambda s: network(genomes, s).squeeze(-1), state0, 1499)
    stats = RolloutStats()
    steps, state = balance_steps_compiled(plant, network, genomes, state0, 1499, steps_per_call=1,
                                          compile=True, shrink=0.0, return_state=True, stats=stats)
    assert stats.compiled and torch.equal(steps, expected)
    assert len(set(steps.tolist())) > 15  # failure times spread out
    _, eager_state = balance_steps_compiled(plant, network, genomes, state0, 1499, compile=False,
                                            return_state=True)
    torch.testing.assert_close(state, eager_state, rtol=1e-10, atol=1e-12)
