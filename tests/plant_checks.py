"""Helpers the plant tests share: open-loop rollouts, first-principles energies, and a known
stabilizing controller of the single pole.

The energies here are written from the geometry of the bodies only (positions and
velocities of the mass elements), never from a plant's equations of motion, so that a
conserved energy is an independent check of those equations.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

# Two-point Gauss-Legendre nodes on [0, 1] (weights 1/2 each): exact for the quadratic
# integrands of a uniform rod's kinetic and potential energy along its length.
_ROD_NODES = (0.5 - 0.5 / math.sqrt(3.0), 0.5 + 0.5 / math.sqrt(3.0))


def rod_energies(
    base: tuple[Tensor, Tensor],
    base_velocity: tuple[Tensor, Tensor],
    angle: Tensor,
    rate: Tensor,
    mass: float,
    length: float,
    g: float,
) -> tuple[Tensor, Tensor]:
    """(kinetic, potential) energy in J of a uniform rod in the vertical (x, y) plane.

    The rod starts at `base` (moving at `base_velocity`) and points along `angle`, measured
    counter-clockwise from +x and turning at `rate`; gravity g acts along -y. The energies
    are the integrals over the rod's mass elements of |v|^2 / 2 and of g y.
    """
    kinetic = potential = torch.zeros_like(angle)
    for node in _ROD_NODES:
        arm = node * length
        height = base[1] + arm * torch.sin(angle)
        v_x = base_velocity[0] - arm * torch.sin(angle) * rate
        v_y = base_velocity[1] + arm * torch.cos(angle) * rate
        kinetic = kinetic + 0.25 * mass * (v_x**2 + v_y**2)
        potential = potential + 0.5 * mass * g * height
    return kinetic, potential


def cart_with_poles_energy(
    state: Tensor, M: float, poles: list[tuple[float, float]], g: float
) -> Tensor:
    """Energy of a cart of mass M with uniform poles hinged on it. `state` is
    (x, x_dot, theta_1, theta_1_dot, ...), angles from the upright toward +x; `poles` lists
    (mass, half length) per pole."""
    x_dot = state[..., 1]
    zero = torch.zeros_like(x_dot)
    total = 0.5 * M * x_dot**2
    for i, (mass, half_length) in enumerate(poles):
        theta, theta_dot = state[..., 2 + 2 * i], state[..., 3 + 2 * i]
        kinetic, potential = rod_energies(
            (state[..., 0], zero),
            (x_dot, zero),
            math.pi / 2 - theta,
            -theta_dot,
            mass,
            2 * half_length,
            g,
        )
        total = total + kinetic + potential
    return total


def rollout(plant, state: Tensor, inputs: Tensor) -> Tensor:
    """States after applying inputs[0], inputs[1], ... in turn: shape inputs.shape[:1] +
    state.shape."""
    states = []
    for u in inputs:
        state = plant.step(state, u)
        states.append(state)
    return torch.stack(states)


def relative_energy_drift(plant, energy, state0: Tensor, n_steps: int) -> float:
    """max over time and batch of |E(t) - E(0)| / |E(0)| with zero input, E = energy(state)."""
    e0 = energy(state0)
    assert bool((e0.abs() > 1e-3).all()), "pick start states with clearly non-zero energy"
    u = torch.zeros(
        state0.shape[:-1] + ((plant.n_inputs,) if plant.n_inputs > 1 else ()), dtype=state0.dtype
    )
    state, drift = state0, torch.zeros_like(e0)
    for _ in range(n_steps):
        state = plant.step(state, u)
        drift = torch.maximum(drift, (energy(state) - e0).abs() / e0.abs())
    return float(drift.max())


def stabilizer(n_hidden: int = 10, dtype: torch.dtype = torch.float64) -> Tensor:
    """A paper-network genome (4 inputs, ``n_hidden`` units) that is, for small states, about
    the linear feedback u = x + 2 x_dot + 30 theta + 5 theta_dot, which balances the paper's
    single pole: one hidden unit carries the feedback in its near-linear range."""
    hidden = torch.zeros(5, n_hidden, dtype=dtype)
    hidden[:4, 0] = 0.04 * torch.tensor([1.0, 2.0, 30.0, 5.0], dtype=dtype)
    output = torch.zeros(n_hidden + 1, 1, dtype=dtype)
    output[0, 0] = 10.0
    return torch.cat((hidden.flatten(), output.flatten()))
