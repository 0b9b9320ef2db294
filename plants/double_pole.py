"""Two poles hinged side by side on one cart: the paper's double-pole plant (section 4.2)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from plants._base import CartPole, check_parameter
from plants.single_pole import pole_energy


class DoublePole(CartPole):
    """Cart and two uniform poles, each hinged on the cart, on a track (frictionless by default).

    State (x, x_dot, theta1, theta1_dot, theta2, theta2_dot): cart position in m and
    velocity in m/s, then each pole's angle from the upright in rad (positive toward +x)
    and its rate in rad/s. Input u: force on the cart in N; shape = the batch shape.

    Integrates the standard frictionless double pole (Wieland, "Evolving neural network
    controllers for unstable systems", IJCNN 1991), the model of the NEAT/ESP/CoSyNE
    benchmark without its friction terms, with sums over the poles i = 1, 2:

        x_dd      = (u + sum_i [m_i l_i th_i_d^2 sin th_i - 3/4 m_i g sin th_i cos th_i])
                    / (M + sum_i m_i (1 - 3/4 cos^2 th_i))
        th_i_dd   = 3 / (4 l_i) (g sin th_i - x_dd cos th_i)

    The paper prints this as eqs. (12)-(14) with errors: the pole-2 term of (12) carries the
    wrong sign, (14) has "+ x_dd cos th_2", and (13)-(14) write th_dot for th_ddot. As
    printed they do not conserve energy at u = 0 (docs/design.md, section 2.3); the form above
    agrees with (10), (11) and (13) and with m2 = 0 reduces to the single pole exactly.

    Friction, the literature's standard benchmark (Wieland 1991; the equations of Gomez and
    Miikkulainen's double pole, which NEAT and ESP integrate): a cart-track force
    mu_c sgn(x_d) against the cart's motion and a hinge torque mu_p th_i_d against each
    pole's rotation,

        x_dd      = (u - mu_c sgn(x_d) + sum_i [m_i l_i th_i_d^2 sin th_i - 3/4 m_i g sin th_i cos th_i
                     + 3/4 mu_p th_i_d cos th_i / l_i]) / (M + sum_i m_i (1 - 3/4 cos^2 th_i))
        th_i_dd   = 3 / (4 l_i) (g sin th_i - x_dd cos th_i - mu_p th_i_d / (m_i l_i))

    (their code writes g = -9.8 with the opposite sign inside; the same equations). These are
    the Euler-Lagrange equations of the frictionless plant with the generalized forces
    -mu_c sgn(x_d) on x and -mu_p th_i_d on th_i, so the mechanical energy changes at the
    rate u x_d - mu_c |x_d| - mu_p sum_i th_i_d^2. The benchmark's values are mu_c = 0.0005 N
    and mu_p = 0.000002 N m s (NEAT's published code applies mu_p only); its network acts every
    two RK4 steps of 0.01 s (`substeps = 2`). With mu_c = mu_p = 0 and substeps = 1 (the
    defaults) the arithmetic is exactly the frictionless plant's.

    Args:
        M: cart mass in kg (> 0), paper 1.0.
        m1: long-pole mass in kg (> 0), paper 0.1.
        m2: short-pole mass in kg (>= 0; 0 leaves a massless pole that does not act on the
            cart), paper 0.01.
        l1, l2: HALF lengths of the long and short pole in m (> 0), paper 0.5 and 0.05.
        g: gravitational acceleration in m/s^2 (> 0), 9.8.
        angle_limit: failure angle in rad for both poles, paper 15 degrees.
        track_limit: failure cart position in m, paper +-2.4.
        dt: integration step in s, paper 0.01. integrator: "euler" (paper) or "rk4".
        mu_c: cart-track friction in N (>= 0), 0 (the benchmark: 0.0005).
        mu_p: pole-hinge friction in N m s (>= 0; needs m2 > 0), 0 (the benchmark: 0.000002).
        substeps: integration steps of `dt` per `step` call, the input held (>= 1), 1 (the
            benchmark: 2, one network action every 0.02 s).

    Verified against (tests/test_plants_double_pole.py): with m2 = 0 the first four state
    components equal `SinglePole` (eqs. 10-11) under both integrators to 1e-12 over 200
    steps (measured 5e-14); total mechanical energy of cart and two uniform rods, computed
    from first principles, conserved under RK4 at 1 ms with u = 0 to a relative drift below
    1e-10 over 2 s (measured 1.4e-11; Euler at 1 ms: 1.5e-2; the printed eqs. (12)-(14)
    under RK4: 0.12); batched runs equal single runs; `torch.autograd.gradcheck` of a
    3-step rollout. The friction (tests/test_double_pole_standard.py): zero friction equals
    the frictionless plant to the bit; each term changes the accelerations by exactly the
    amounts above, with the signs that oppose the motion; the energy rate, by autograd of the
    first-principles energy, equals u x_d - mu_c |x_d| - mu_p sum_i th_i_d^2 (1e-10); and a
    line-by-line transcription of NEAT's published `CartPole::step` (GRAVITY = -9.8,
    MUP = 0.000002) gives the same derivatives, and of its `performAction` (two of its RK4
    steps) the same step as substeps = 2 (1e-13).
    """

    n_state = 6
    n_inputs = 1
    state_names = ("x", "x_dot", "theta1", "theta1_dot", "theta2", "theta2_dot")
    angle_indices = (2, 4)

    def __init__(
        self,
        *,
        M: float = 1.0,
        m1: float = 0.1,
        m2: float = 0.01,
        l1: float = 0.5,
        l2: float = 0.05,
        g: float = 9.8,
        angle_limit: float = math.radians(15.0),
        track_limit: float = 2.4,
        dt: float = 0.01,
        integrator: str = "euler",
        mu_c: float = 0.0,
        mu_p: float = 0.0,
        substeps: int = 1,
    ) -> None:
        super().__init__(
            angle_limit=angle_limit, track_limit=track_limit, dt=dt, integrator=integrator
        )
        self._set_positive(M=M, m1=m1, l1=l1, l2=l2, g=g)
        self.m2 = check_parameter("m2", m2, allow_zero=True)
        self.mu_c = check_parameter("mu_c", mu_c, allow_zero=True)
        self.mu_p = check_parameter("mu_p", mu_p, allow_zero=True)
        if self.mu_p and not self.m2:
            raise ValueError("mu_p > 0 needs m2 > 0: a massless pole cannot carry hinge friction")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = substeps

    def step(self, state: Tensor, u: Tensor) -> Tensor:
        """Advance `state` by `substeps` integration steps of `dt`, `u` held over all of them."""
        for _ in range(self.substeps):
            state = super().step(state, u)
        return state

    def _derivative(self, state: Tensor, u: Tensor) -> Tensor:
        _, x_dot, theta1, theta1_dot, theta2, theta2_dot = state.unbind(-1)
        sin1, cos1 = torch.sin(theta1), torch.cos(theta1)
        sin2, cos2 = torch.sin(theta2), torch.cos(theta2)
        force1, mass1 = self._effective_force_and_mass(self.m1, self.l1, sin1, cos1, theta1_dot)
        force2, mass2 = self._effective_force_and_mass(self.m2, self.l2, sin2, cos2, theta2_dot)
        push = u - self.mu_c * torch.sign(x_dot) if self.mu_c else u
        x_dd = (push + force1 + force2) / (self.M + mass1 + mass2)
        theta1_dd = self._angular_acceleration(self.m1, self.l1, sin1, cos1, theta1_dot, x_dd)
        theta2_dd = self._angular_acceleration(self.m2, self.l2, sin2, cos2, theta2_dot, x_dd)
        return torch.stack((x_dot, x_dd, theta1_dot, theta1_dd, theta2_dot, theta2_dd), dim=-1)

    def _effective_force_and_mass(
        self, m: float, l: float, sin: Tensor, cos: Tensor, rate: Tensor  # noqa: E741
    ) -> tuple[Tensor, Tensor]:
        """Wieland's effective force m l th_d^2 sin - 3/4 m g sin cos (+ 3/4 mu_p th_d cos / l
        with hinge friction) and effective mass m (1 - 3/4 cos^2) of one pole on the cart."""
        force = m * l * rate**2 * sin - 0.75 * m * self.g * sin * cos
        if self.mu_p:
            force = force + 0.75 * self.mu_p * rate * cos / l
        return force, m * (1.0 - 0.75 * cos**2)

    def _angular_acceleration(
        self, m: float, l: float, sin: Tensor, cos: Tensor, rate: Tensor, x_dd: Tensor  # noqa: E741
    ) -> Tensor:
        """3 / (4 l) (g sin - x_dd cos - mu_p th_d / (m l)), the hinge term only with friction."""
        torque = self.g * sin - x_dd * cos
        if self.mu_p:
            torque = torque - self.mu_p * rate / (m * l)
        return 0.75 / l * torque

    def energy(self, state: Tensor) -> Tensor:
        """Total mechanical energy in J (cart and both uniform poles; zero height at the hinge)."""
        self.check_state(state)
        _, x_dot, theta1, theta1_dot, theta2, theta2_dot = state.unbind(-1)
        cart = 0.5 * self.M * x_dot**2
        pole1 = pole_energy(self.m1, self.l1, self.g, x_dot, theta1, theta1_dot)
        pole2 = pole_energy(self.m2, self.l2, self.g, x_dot, theta2, theta2_dot)
        return cart + pole1 + pole2
