"""What the continuous-time plants share: parameter checks, shape checks, Euler/RK4 steps.

A plant subclasses `ODEPlant`, sets the class attributes `n_state`, `n_inputs` and
`state_names`, and implements `_derivative(state, u)`, the continuous-time dynamics
d(state)/dt written with elementwise torch operations over any leading batch shape.
`ODEPlant.step` then advances the state by one fixed step `dt` with the chosen integrator.

Non-finite values are not errors: a NaN or inf in a state or an input propagates through
`step` unchanged in kind, and `CartPole.failed` reports such a state as failed, so a rollout
never mistakes a diverged run for a long success.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

Derivative = Callable[[Tensor, Tensor], Tensor]


def check_parameter(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Return `value` as a float if it is finite and positive (or zero when `allow_zero`).

    Raises `ValueError` naming the constructor argument otherwise.
    """
    value = float(value)
    low_ok = value >= 0.0 if allow_zero else value > 0.0
    if not (math.isfinite(value) and low_ok):
        bound = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a finite {bound} number, got {value!r}")
    return value


def euler_step(derivative: Derivative, state: Tensor, u: Tensor, dt: float) -> Tensor:
    """One explicit (forward) Euler step, the integrator of the paper (section 4.2)."""
    return state + dt * derivative(state, u)


def rk4_step(derivative: Derivative, state: Tensor, u: Tensor, dt: float) -> Tensor:
    """One classical fourth-order Runge-Kutta step, the input held constant over the step."""
    k1 = derivative(state, u)
    k2 = derivative(state + 0.5 * dt * k1, u)
    k3 = derivative(state + 0.5 * dt * k2, u)
    k4 = derivative(state + dt * k3, u)
    return state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


INTEGRATORS = {"euler": euler_step, "rk4": rk4_step}


class ODEPlant:
    """A plant x' = f(x, u) advanced by a fixed-step integrator.

    Args:
        dt: integration step in s (> 0); 0.01 s in the paper.
        integrator: "euler" (the paper's) or "rk4".

    Shapes: `state` is (..., n_state) for any leading batch shape; `u` has exactly the batch
    shape when `n_inputs == 1`, and the batch shape plus (n_inputs,) otherwise. Any device and
    dtype; every operation is differentiable in the state and the input.
    """

    n_state: int
    n_inputs: int
    state_names: tuple[str, ...]

    def __init__(self, *, dt: float = 0.01, integrator: str = "euler") -> None:
        self.dt = check_parameter("dt", dt)
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
        self.integrator = integrator

    def _set_positive(self, **values: float) -> None:
        """Check each named physical parameter with `check_parameter` and store it."""
        for name, value in values.items():
            setattr(self, name, check_parameter(name, value))

    def step(self, state: Tensor, u: Tensor) -> Tensor:
        """Advance `state` by `dt` under the input `u` (held constant over the step).

        Raises `ValueError` on a wrong state width or an input shape that does not match
        the state's batch shape. NaN or inf entries are not errors: they propagate.
        """
        u = self.check_input(state, u)
        return INTEGRATORS[self.integrator](self._derivative, state, u, self.dt)

    def derivative(self, state: Tensor, u: Tensor) -> Tensor:
        """The continuous-time dynamics d(state)/dt, shaped like `state`."""
        return self._derivative(state, self.check_input(state, u))

    def _derivative(self, state: Tensor, u: Tensor) -> Tensor:
        raise NotImplementedError

    def check_state(self, state: Tensor) -> None:
        """Raise `ValueError` unless `state` is a tensor whose last dimension is `n_state`."""
        if not isinstance(state, Tensor) or state.dim() == 0 or state.shape[-1] != self.n_state:
            got = tuple(state.shape) if isinstance(state, Tensor) else type(state).__name__
            raise ValueError(
                f"{type(self).__name__} state must have shape (..., {self.n_state}) "
                f"ordered {self.state_names}, got {got}"
            )

    def check_input(self, state: Tensor, u: Tensor | float) -> Tensor:
        """Check `state`, and return `u` as a tensor of the shape `state` calls for."""
        self.check_state(state)
        u = torch.as_tensor(u, dtype=state.dtype, device=state.device)
        batch = tuple(state.shape[:-1])
        expected = batch if self.n_inputs == 1 else batch + (self.n_inputs,)
        if tuple(u.shape) != expected:
            raise ValueError(
                f"{type(self).__name__} input u must have shape {expected} for a state of "
                f"shape {tuple(state.shape)}, got {tuple(u.shape)}"
            )
        return u


class CartPole(ODEPlant):
    """An `ODEPlant` on a cart with a failure test on the track and on every pole angle.

    Args:
        angle_limit: failure angle in rad (> 0) applied to every pole; 15 degrees in the paper.
        track_limit: half-length of the track in m (> 0); the paper's track is +-2.4 m.
        dt, integrator: as in `ODEPlant`.

    Subclasses name the state entries holding pole angles in `angle_indices`; the cart
    position is entry 0.
    """

    angle_indices: tuple[int, ...]

    def __init__(
        self,
        *,
        angle_limit: float = math.radians(15.0),
        track_limit: float = 2.4,
        dt: float = 0.01,
        integrator: str = "euler",
    ) -> None:
        super().__init__(dt=dt, integrator=integrator)
        self._set_positive(angle_limit=angle_limit, track_limit=track_limit)

    def failed(self, state: Tensor) -> Tensor:
        """Bool tensor of the batch shape: the cart is off the track (|x| > track_limit),
        some pole is past the angle limit (|theta_i| > angle_limit), or some entry of the
        state is NaN or infinite."""
        self.check_state(state)
        failed = state[..., 0].abs() > self.track_limit
        for i in self.angle_indices:  # one column at a time: no gather, which would not fuse
            failed = failed | (state[..., i].abs() > self.angle_limit)
        return failed | ~torch.isfinite(state).all(dim=-1)
