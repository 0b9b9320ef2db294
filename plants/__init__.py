"""Batched, differentiable torch simulations of the paper's plants.

Each dynamic plant takes states of any leading batch shape, on any device and dtype, and
is differentiable in the state and the input: `plant.step(state, u) -> next_state`, with
`plant.dt` and `plant.integrator` ("euler", the paper's, or "rk4"). Depends on torch only.

`ODEPlant` and `CartPole` are the bases a plant of the user's own subclasses: it defines its
state's size and names and its dynamics `_derivative`, and gets the integrators, the shape
checks, the failure test (`CartPole`) and both rollout paths, the compiled one included (their
docstrings give the whole contract).
"""

from plants._base import CartPole, ODEPlant
from plants.arx import ARXSystem
from plants.double_pole import DoublePole
from plants.one_link_arm import OneLinkArm
from plants.single_pole import SinglePole
from plants.two_link_arm import TwoLinkArm

__all__ = ["ARXSystem", "CartPole", "DoublePole", "ODEPlant", "OneLinkArm", "SinglePole", "TwoLinkArm"]
