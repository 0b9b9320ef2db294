"""Two uniform links in a vertical plane: the paper's two-link arm (section 4.3)."""

from __future__ import annotations

import torch
from torch import Tensor

from plants._base import ODEPlant


class TwoLinkArm(ODEPlant):
    """Planar two-link manipulator with revolute joints, driven by two joint torques.

    State (q1, q2, q1_dot, q2_dot): q1 the angle of link 1 from the horizontal, q2 the angle
    of link 2 relative to link 1, in rad, and their rates in rad/s. Input u: the joint
    torques (tau1, tau2) in N m; shape = the batch shape plus (2,).

    Integrates M(q) q_dd + C(q, q_dot) q_dot + G(q) = tau in the standard form of Spong,
    Hutchinson and Vidyasagar, "Robot Modeling and Control" (2006), chapter 7, the planar
    elbow manipulator, with centre-of-mass distances lc_i = l_i / 2 and I_i about the
    centre of mass:

        M11 = m1 lc1^2 + I1 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I2
        M12 = m2 (lc2^2 + l1 lc2 cos q2) + I2,      M22 = m2 lc2^2 + I2
        C q_dot = [-h (2 q1_d q2_d + q2_d^2), h q1_d^2],   h = m2 l1 lc2 sin q2
        G = [(m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2), m2 lc2 g cos(q1 + q2)]

    The paper's eqs. (17)-(18) print this model garbled (misplaced brackets, stray "Y_i"
    symbols where the accelerations belong, a Coriolis term q1_d q2_d where 2 q1_d q2_d
    belongs); docs/design.md, section 2.5, records the reading.

    Args:
        m1, m2: link masses in kg (> 0), paper 10 and 5.
        l1, l2: link lengths in m (> 0), paper 1.0 and 1.0.
        I1, I2: link moments of inertia about their centres of mass in kg m^2 (> 0),
            paper 10/12 and 5/12 (uniform rods, m l^2 / 12).
        g: gravitational acceleration in m/s^2 (> 0), 9.8.
        dt: step in s, default 0.01. integrator: "euler" (paper) or "rk4".

    Verified against (tests/test_plants_two_link_arm.py): the acceleration equals the
    Euler-Lagrange equations derived by autograd from first-principles kinetic and
    potential energies of two uniform links (to 1e-11, measured 1.7e-13); M(q) symmetric
    positive definite and the Hessian of that kinetic energy; x^T (M_dot - 2 C) x = 0 with
    M_dot from autograd (to 1e-12); G(q) holds the arm still; energy conserved under RK4
    at 1 ms with u = 0 to a relative drift below 5e-8 over 2 s (measured 7.0e-9, RK4
    truncation error that falls 16-fold when dt halves; Euler: 4.6e-2); batched runs equal
    single runs; `torch.autograd.gradcheck` of a 3-step rollout.
    """

    n_state = 4
    n_inputs = 2
    state_names = ("q1", "q2", "q1_dot", "q2_dot")

    def __init__(
        self,
        *,
        m1: float = 10.0,
        m2: float = 5.0,
        l1: float = 1.0,
        l2: float = 1.0,
        I1: float = 10.0 / 12.0,
        I2: float = 5.0 / 12.0,
        g: float = 9.8,
        dt: float = 0.01,
        integrator: str = "euler",
    ) -> None:
        super().__init__(dt=dt, integrator=integrator)
        self._set_positive(m1=m1, m2=m2, l1=l1, l2=l2, I1=I1, I2=I2, g=g)
        self.lc1 = 0.5 * self.l1
        self.lc2 = 0.5 * self.l2

    def _mass_entries(self, q2: Tensor) -> tuple[Tensor, Tensor, float]:
        """(M11, M12, M22) of the inertia matrix at relative angle q2."""
        coupling = self.m2 * self.l1 * self.lc2 * torch.cos(q2)
        m22 = self.m2 * self.lc2**2 + self.I2
        m12 = m22 + coupling
        m11 = self.m1 * self.lc1**2 + self.I1 + self.m2 * (self.l1**2 + self.lc2**2) + self.I2
        return m11 + 2.0 * coupling, m12, m22

    def mass_matrix(self, q: Tensor) -> Tensor:
        """Inertia matrix M(q) in kg m^2, shape (..., 2, 2), for joint angles q (..., 2)."""
        m11, m12, m22 = self._mass_entries(q[..., 1])
        m22 = torch.full_like(m11, m22)
        return torch.stack((torch.stack((m11, m12), -1), torch.stack((m12, m22), -1)), -2)

    def coriolis(self, q: Tensor, q_dot: Tensor) -> Tensor:
        """Coriolis and centrifugal torques C(q, q_dot) q_dot in N m, shape (..., 2)."""
        h = self.m2 * self.l1 * self.lc2 * torch.sin(q[..., 1])
        q1_dot, q2_dot = q_dot.unbind(-1)
        return torch.stack((-h * (2.0 * q1_dot * q2_dot + q2_dot**2), h * q1_dot**2), -1)

    def coriolis_matrix(self, q: Tensor, q_dot: Tensor) -> Tensor:
        """C(q, q_dot) of Christoffel form, shape (..., 2, 2): C q_dot equals `coriolis`
        and M_dot - 2 C is skew-symmetric (the passivity property)."""
        h = self.m2 * self.l1 * self.lc2 * torch.sin(q[..., 1])
        q1_dot, q2_dot = q_dot.unbind(-1)
        row1 = torch.stack((-h * q2_dot, -h * (q1_dot + q2_dot)), -1)
        row2 = torch.stack((h * q1_dot, torch.zeros_like(h)), -1)
        return torch.stack((row1, row2), -2)

    def gravity(self, q: Tensor) -> Tensor:
        """Gravity torques G(q) in N m, shape (..., 2): the torques that hold the arm still."""
        q1, q2 = q.unbind(-1)
        outer = self.m2 * self.lc2 * self.g * torch.cos(q1 + q2)
        inner = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g * torch.cos(q1)
        return torch.stack((inner + outer, outer), -1)

    def _derivative(self, state: Tensor, u: Tensor) -> Tensor:
        q, q_dot = state[..., :2], state[..., 2:]
        rhs1, rhs2 = (u - self.coriolis(q, q_dot) - self.gravity(q)).unbind(-1)
        m11, m12, m22 = self._mass_entries(q[..., 1])
        det = m11 * m22 - m12**2
        q1_dd = (m22 * rhs1 - m12 * rhs2) / det
        q2_dd = (m11 * rhs2 - m12 * rhs1) / det
        return torch.cat((q_dot, torch.stack((q1_dd, q2_dd), -1)), -1)

    def energy(self, state: Tensor) -> Tensor:
        """Total mechanical energy in J, 1/2 q_dot^T M q_dot plus the links' potential energy
        (zero height at joint 1)."""
        self.check_state(state)
        q, q_dot = state[..., :2], state[..., 2:]
        q1, q2 = q.unbind(-1)
        kinetic = 0.5 * torch.einsum("...i,...ij,...j->...", q_dot, self.mass_matrix(q), q_dot)
        heights = self.m1 * self.lc1 * torch.sin(q1) + self.m2 * (
            self.l1 * torch.sin(q1) + self.lc2 * torch.sin(q1 + q2)
        )
        return kinetic + self.g * heights
