"""A fast rollout engine: the whole closed-loop step of a population fused into one kernel.

- `balance_steps_fast(plant, network, genomes, state0, max_steps)` returns what
  `neuroevo.rollouts.eager.balance_steps(plant, lambda s: network(genomes, s).squeeze(-1), state0,
  max_steps)` returns: the paper's cart-pole fitness, in steps.
- `tracking_error_fast(plant, network, genomes, q_desired, qd_desired, state0, n_steps,
  torque_scale=...)` returns what `neuroevo.rollouts.eager.tracking_error` returns for the policy
  e -> network(genomes, e) * torque_scale: the integral of the arm fitness, eq. (20).

`network` is a `BatchedMLP` and `genomes` its (P, n_weights) population.

How it is fast (docs/design.md, section 4: per-call overhead, not arithmetic, dominates at the
paper's population of 100; on this machine a compiled call costs about 26 us whatever it
does):

- One step of the closed loop (network, plant dynamics and integrator, failure test, alive
  mask and step count, or the tracking errors and their integral) is written with
  elementwise operations on (P,) tensors, one per state component, weight and hidden unit,
  and `torch.compile` turns it into a single loop over the population (one C++ or Triton
  kernel). The network is explicit sums over its inputs and hidden units, which fuse, not
  `baddbmm`, which does not; its weights are laid out once per call (`kernel_weights`) so
  every row the kernel reads is contiguous.
- `STEPS_PER_CALL` steps are unrolled in one compiled call (the overhead is per call).
- The network's activation, eq. (15), is computed as printed, 2 / (1 + e^-a) - 1, with an
  exponential written in arithmetic (`_exp`) that the compiler inlines: a library `tanh` or
  `exp` is a function call, around which every vector register is saved and restored
  (tanh -> library exp: 1.6x on the step; library exp -> `_exp`: 1.7x more).
- The cart-pole loop tests for survivors only every `check_every` steps (the one
  device-to-host sync) and stops when none is left; at each test, when at most `SHRINK` of
  the batch is alive, it compacts the batch to the survivors (padded to a multiple of
  `ALIGN`), so failed individuals stop costing work.
- A whole population runs a kernel compiled for its exact size; compacted (and padded tiny)
  batches run one compiled for any size (`_Kernel`). torch caches the compiled code on disk:
  a first call compiles (20 to 80 s on this machine for the paper's networks, two kernels
  for a run that compacts), a first call in a later process traces and loads (2 to 6 s).

Measured on the 2-core development machine, float32, the paper's networks (the benchmark
`python -m neuroevo.benchmarks.rollouts` gives the throughput table):

- steps per call (SinglePole, P = 100 / 10,000, M individual-steps/s on 2 threads): 2:
  4.0 / 42; 3: 5.4 / 34; 4: 6.3-7.5 / 42-53; 5: 7.0-7.4 / 44-49; 6: 7.9 / 38; 8: 7.6 / 41;
  10: 9.8 / 39 (before `_exp`, which raised 5 to 8.6-9.0 / 78). A first compile takes about
  twice as long at 5 as at 1 (42 against 18 s) and again twice at 10, so 5 it is.
- compaction (SinglePole, 2 threads, `shrink` 0 against 0.5): P = 100 with one controller
  that balances 20,000 steps: 470 against 221 ms; P = 1,000, the same: 614 against 242 ms;
  P = 10,000 of the paper's random controllers, one of which balances 100,000 steps: 14.7
  against 1.3 s. It pays at every size: on.
- the arms (P = 100, 1,000 steps, the recipes' settings): the eager fitness takes 93 ms
  (one link) and 179 ms (two links) a generation, the fused one 9 and 12 ms: 10x and 15x,
  far beyond the 1.5x that would make it not worth having.

Supported plants: the fused formulas cover `plants.SinglePole`, `plants.DoublePole`,
`plants.OneLinkArm` and `plants.TwoLinkArm` (matched by class, so a subclass that changes
the physics is not mistaken for its parent), either integrator; any other plant runs the
same compiled loop around its own `step` (and `failed`).

Agreement with the eager path: the formulas are the plants' expressions in the plants'
order (run eagerly they equal `plant.step` bit for bit, which tests/test_engine.py checks),
but compiled code computes sin and cos with other library routines than eager torch, and the
activation as 2 / (1 + e^-a) - 1 rather than tanh(a / 2), so states agree to round-off, not
to the bit. The failure steps are then identical unless the closed loop amplifies round-off:
the paper's random controllers (weights in [-10, 10]) are high-gain and make the Euler loop
chaotic, and there a few-ulp difference can move a failure by some steps, as would running
the eager code on another CPU or perturbing one weight by an ulp (`neuroevo bench`'s
agreement rows, 2,000 such controllers, 3,000 steps, float32: single pole none, double pole
56, by up to 42 steps). Measured earlier on 3 x 2,000 such
random controllers over 3,000 steps, failure steps that differ from `balance_steps`: single
pole 6 in 6,000 (float32), 1 (float64); double pole 186 (float32), 7 (float64); on moderate
controllers (weights in [-1, 1], the tests' populations) none. The two-link arm's tracking
error is as sensitive: on the recipe's random population the largest relative difference
(0.1 in float32, 1e-4 in float64) equals what one ulp on every weight does to the eager
error itself (0.09 and 1e-4).

What that means for a search: a GA selects on these failure times, so once one differs the
two runs breed different populations. The 10-seed double-pole study of the README
(recipes/double_pole.toml, MGA, seeds 0-9) solves every seed both ways, at generations
93 [80, 138] (median [quartiles]) with the eager rollout and 131.5 [116, 151] fused. That is
why the tasks use this engine only when a recipe asks for it (``[task] rollout = "fused"``):
the default, eager, reproduces the README's figures exactly.

Compilation is skipped and the plain eager path used instead (the network's `baddbmm` and
the plant's own `step`, exactly `balance_steps`'s and `tracking_error`'s arithmetic) when
the environment variable NEUROEVO_COMPILE is "0" (or "false", "no", "off"), when
`compile=False` is passed, or, with a warning, when compiling or running the compiled kernel
fails (the failure is remembered: no retry in the process).
"""
from __future__ import annotations

import math
import os
import types
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

from neuroevo.rollouts.eager import advance, tracking_error

COMPILE_ENV = "NEUROEVO_COMPILE"
STEPS_PER_CALL = 5  # steps unrolled in one compiled call
SHRINK = 0.5  # compact the cart-pole batch when at most this fraction of it is alive
ALIGN = 16  # compacted and tiny batches are padded to a multiple of this many individuals
ROLLOUTS = ("eager", "fused")  # the tasks' `rollout` setting: neuroevo.rollouts.eager, or this engine

Components = tuple[Tensor, ...]


def compile_enabled() -> bool:
    """False when NEUROEVO_COMPILE is "0", "false", "no" or "off", or torch has no compiler."""
    flag = os.environ.get(COMPILE_ENV, "1").strip().lower()
    return flag not in ("0", "false", "no", "off") and hasattr(torch, "compile")


class RolloutStats:
    """What one fast rollout did: `steps` simulated (for the cart-poles the loop's length, a
    multiple of the check interval unless it reached `max_steps`), `calls` of the step
    function (compiled calls, or eager steps), `batch_sizes` after each compaction, and
    whether the compiled kernel ran (`compiled`)."""

    def __init__(self):
        self.steps, self.calls, self.batch_sizes, self.compiled = 0, 0, [], False

    def __repr__(self):
        return (f"RolloutStats(steps={self.steps}, calls={self.calls}, "
                f"batch_sizes={self.batch_sizes}, compiled={self.compiled})")


# --- the plants' dynamics on tuples of (P,) components ---------------------------------------
# The plants' expressions in the plants' order, so that run eagerly they equal `plant.step`
# to the bit (tests/test_engine.py). A derivative takes the state components and the input
# (one tensor, or a tuple of them for the two-link arm) and returns the components' rates.

def _single_pole(plant):
    total_mass, ml, length, g = plant.M + plant.m, plant.m * plant.l, plant.l, plant.g

    def derivative(s, u):
        _, x_dot, theta, theta_dot = s
        sin, cos = torch.sin(theta), torch.cos(theta)
        theta_dd = (total_mass * g * sin - cos * (u + ml * theta_dot**2 * sin)) / (
            (4.0 / 3.0) * total_mass * length - ml * cos**2
        )
        x_dd = (u + ml * (theta_dot**2 * sin - theta_dd * cos)) / total_mass
        return x_dot, x_dd, theta_dot, theta_dd

    return derivative


def _double_pole(plant):
    """`DoublePole`'s dynamics, its friction terms (mu_c, mu_p) included where they are not
    zero; the derivative carries the plant's `substeps` for `_integrator`."""
    M, g, poles = plant.M, plant.g, ((plant.m1, plant.l1), (plant.m2, plant.l2))
    mu_c, mu_p = plant.mu_c, plant.mu_p

    def effective_force_and_mass(m, l, sin, cos, rate):
        force = m * l * rate**2 * sin - 0.75 * m * g * sin * cos
        if mu_p:
            force = force + 0.75 * mu_p * rate * cos / l
        return force, m * (1.0 - 0.75 * cos**2)

    def angular_acceleration(m, l, sin, cos, rate, x_dd):
        torque = g * sin - x_dd * cos
        if mu_p:
            torque = torque - mu_p * rate / (m * l)
        return 0.75 / l * torque

    def derivative(s, u):
        _, x_dot, theta1, theta1_dot, theta2, theta2_dot = s
        trig = [(torch.sin(a), torch.cos(a)) for a in (theta1, theta2)]
        rates = (theta1_dot, theta2_dot)
        (force1, mass1), (force2, mass2) = (
            effective_force_and_mass(m, l, sin, cos, rate)
            for (m, l), (sin, cos), rate in zip(poles, trig, rates)
        )
        push = u - mu_c * torch.sign(x_dot) if mu_c else u
        x_dd = (push + force1 + force2) / (M + mass1 + mass2)
        theta1_dd, theta2_dd = (angular_acceleration(m, l, sin, cos, rate, x_dd)
                                for (m, l), (sin, cos), rate in zip(poles, trig, rates))
        return x_dot, x_dd, theta1_dot, theta1_dd, theta2_dot, theta2_dd

    derivative.substeps = plant.substeps
    return derivative


def _one_link_arm(plant):
    gravity, inertia = 0.5 * plant.m * plant.g * plant.l, plant.inertia

    def derivative(s, u):
        q, q_dot = s
        return q_dot, (u - gravity * torch.cos(q)) / inertia

    return derivative


def _two_link_arm(plant):
    m1, m2, l1, lc1, lc2, g = plant.m1, plant.m2, plant.l1, plant.lc1, plant.lc2, plant.g
    m22 = m2 * lc2**2 + plant.I2
    m11_rest = m1 * lc1**2 + plant.I1 + m2 * (l1**2 + lc2**2) + plant.I2

    def derivative(s, u):
        q1, q2, q1_dot, q2_dot = s
        h = m2 * l1 * lc2 * torch.sin(q2)
        coriolis1, coriolis2 = -h * (2.0 * q1_dot * q2_dot + q2_dot**2), h * q1_dot**2
        outer = m2 * lc2 * g * torch.cos(q1 + q2)
        inner = (m1 * lc1 + m2 * l1) * g * torch.cos(q1)
        rhs1, rhs2 = u[0] - coriolis1 - (inner + outer), u[1] - coriolis2 - outer
        coupling = m2 * l1 * lc2 * torch.cos(q2)
        m12 = m22 + coupling
        m11 = m11_rest + 2.0 * coupling
        det = m11 * m22 - m12**2
        return q1_dot, q2_dot, (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det

    return derivative


FUSED_DYNAMICS = {
    "plants.single_pole.SinglePole": _single_pole,
    "plants.double_pole.DoublePole": _double_pole,
    "plants.one_link_arm.OneLinkArm": _one_link_arm,
    "plants.two_link_arm.TwoLinkArm": _two_link_arm,
}


def _class_name(obj) -> str:
    return f"{type(obj).__module__}.{type(obj).__qualname__}"


def _integrator(derivative, integrator: str, dt: float):
    """`plants._base.euler_step` or `rk4_step` on component tuples, in the same order, taken
    `derivative.substeps` times (1 when it has none) with the input held: `DoublePole.step`."""

    def axpy(s, a, k):
        return tuple(x + a * y for x, y in zip(s, k))

    def euler(s, u):
        return axpy(s, dt, derivative(s, u))

    def rk4(s, u):
        k1 = derivative(s, u)
        k2 = derivative(axpy(s, 0.5 * dt, k1), u)
        k3 = derivative(axpy(s, 0.5 * dt, k2), u)
        k4 = derivative(axpy(s, dt, k3), u)
        return tuple(x + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d)
                     for x, a, b, c, d in zip(s, k1, k2, k3, k4))

    one_step, substeps = (euler if integrator == "euler" else rk4), getattr(derivative, "substeps", 1)
    if substeps == 1:
        return one_step

    def steps(s, u):
        for _ in range(substeps):
            s = one_step(s, u)
        return s

    return steps


def _plant_step(plant):
    """`plant.step` on component tuples: the fused formulas where the plant's class has them,
    otherwise the plant's own `step` around a stacked state (and stacked inputs)."""
    make = FUSED_DYNAMICS.get(_class_name(plant))
    if make is not None and plant.integrator in ("euler", "rk4"):
        return _integrator(make(plant), plant.integrator, plant.dt)

    def step(s, u):
        u = torch.stack(u, -1) if isinstance(u, tuple) else u
        return plant.step(torch.stack(s, -1), u).unbind(-1)

    return step


def _failure_test(plant):
    """`CartPole.failed` on component tuples (off the track, a pole past the angle limit, or
    a non-finite entry) for the plants with fused formulas, else the plant's own."""
    if FUSED_DYNAMICS.get(_class_name(plant)) is None:
        return lambda s: plant.failed(torch.stack(s, -1))
    angle_limit, track_limit, angles = plant.angle_limit, plant.track_limit, plant.angle_indices

    def failed(s):
        bad = s[0].abs() > track_limit
        for i in angles:
            bad = bad | (s[i].abs() > angle_limit)
        finite = (s[0] - s[0]) == 0  # x - x is 0 when x is finite, NaN otherwise
        for x in s[1:]:
            finite = finite & ((x - x) == 0)
        return bad | ~finite

    return failed


# --- the network ------------------------------------------------------------------------------
# exp written in arithmetic, which the compiler inlines (the library exp is a call, and made
# the whole step 1.7x slower): Cody-Waite reduction x = n ln2 + r, |r| <= ln2 / 2, a polynomial
# in r (float32: the Cephes expf minimax coefficients; float64: Taylor to r^13), times 2^n made
# from its bits. Measured against float64's exp on [-60, 60]: at most 0.66 (float32) and 1.0
# (float64) epsilon of relative error; torch.exp's own: 0.51 and 0.
_EXP = {
    torch.float32: (0.693145751953125, 1.428606765330187e-06, 23, 127, torch.int32,
                    (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
                     1.6666665459e-1, 5.0000001201e-1)),
    torch.float64: (6.93147180369123816490e-01, 1.90821492927058770002e-10, 52, 1023,
                    torch.int64, tuple(1.0 / math.factorial(k) for k in range(13, 1, -1))),
}


def _exp(x: Tensor) -> Tensor:
    """exp(x) for |x| <= 60, exp(+-60) beyond (so the activation below is still exactly the
    -1 or 1 the true exponential gives), NaN for NaN."""
    if x.dtype not in _EXP:
        return torch.exp(x)
    ln2_hi, ln2_lo, bits, bias, int_type, coefficients = _EXP[x.dtype]
    x = x.clamp(-60.0, 60.0)
    n = torch.round(x * 1.4426950408889634)  # x / ln 2
    r = (x - n * ln2_hi) - n * ln2_lo
    p = coefficients[0]
    for c in coefficients[1:]:
        p = p * r + c
    p = p * (r * r) + r + 1.0
    return p * ((n.to(int_type) + bias) << bits).view(x.dtype)  # times 2^n


def kernel_weights(network, genomes: Tensor) -> tuple[Tensor, Tensor]:
    """(P, n_weights) genomes laid out for the kernel, negated: (n_inputs + 1, n_hidden, P)
    and (n_features + 1, n_outputs, P), contiguous, the bias rows times the bias node's value."""
    hidden, output = network.unflatten(genomes)
    hidden_w = -hidden.permute(1, 2, 0).contiguous()
    output_w = -output.permute(1, 2, 0).contiguous()
    hidden_w[-1] *= network.bias
    output_w[-1] *= network.bias
    return hidden_w, output_w


def _network(network):
    """The `BatchedMLP` outputs as explicit sums over the (P,) rows of `kernel_weights`. The
    weights are negated, so each sum is minus a unit's input a, exactly, and feeds eq. (15)
    as printed, f(a) = 2 / (1 + e^-a) - 1: equal to `bipolar_sigmoid`'s tanh(a / 2) up to
    round-off (a few units in the last place of 1)."""
    n_inputs, n_hidden, n_outputs = network.n_inputs, network.n_hidden, network.n_outputs
    n_features, scale = network.n_features, network.output_scale

    def f(neg_a):
        return 2.0 / (1.0 + _exp(neg_a)) - 1.0

    def outputs(xs: Components, neg_hidden_w: Tensor, neg_output_w: Tensor) -> Components:
        hidden = [] if n_hidden else list(xs)  # without a hidden layer the inputs feed the outputs
        for j in range(n_hidden):
            neg_a = xs[0] * neg_hidden_w[0, j]
            for i in range(1, n_inputs):
                neg_a = neg_a + xs[i] * neg_hidden_w[i, j]
            hidden.append(f(neg_hidden_w[n_inputs, j] + neg_a))
        result = []
        for k in range(n_outputs):
            neg_o = hidden[0] * neg_output_w[0, k]
            for j in range(1, n_features):
                neg_o = neg_o + hidden[j] * neg_output_w[j, k]
            result.append(scale * f(neg_output_w[n_features, k] + neg_o))
        return tuple(result)

    return outputs


# --- the kernels ------------------------------------------------------------------------------
# Each advances the batch by up to `steps` steps; the sub-steps j >= budget (a 0-d integer
# tensor) change nothing, so one compiled function also serves the remainder.

def _cart_pole_kernel(plant, network, steps):
    step, failed, policy = _plant_step(plant), _failure_test(plant), _network(network)

    def kernel(state, alive, count, hidden_w, output_w, budget):
        xs = state.unbind(0)
        for j in range(steps):
            nxt = step(xs, policy(xs, hidden_w, output_w)[0])
            alive = alive & ~failed(nxt) & (budget > j)
            count = count + alive
            xs = tuple(torch.where(alive, a, b) for a, b in zip(nxt, xs))
        return torch.stack(xs), alive, count

    return kernel


def _arm_kernel(plant, network, torque_scale, steps):
    """`tracking_error`'s step: errors against the path rows j of `q_path`/`qd_path` (the
    call's `steps` rows), their squares integrated into `total`, the torques, the step."""
    step, policy, dt, n_joints = _plant_step(plant), _network(network), plant.dt, len(torque_scale)

    def kernel(state, total, hidden_w, output_w, q_path, qd_path, budget):
        xs = state.unbind(0)
        for j in range(steps):
            errors = tuple(q_path[j, i] - xs[i] for i in range(n_joints)) + tuple(
                qd_path[j, i] - xs[n_joints + i] for i in range(n_joints))
            square_sum = errors[0].square()
            for e in errors[1:]:
                square_sum = square_sum + e.square()
            torques = tuple(t * s for t, s in zip(policy(errors, hidden_w, output_w), torque_scale))
            nxt = step(xs, torques if n_joints > 1 else torques[0])
            active = budget > j
            total = torch.where(active, total + square_sum * dt, total)
            xs = tuple(torch.where(active, a, b) for a, b in zip(nxt, xs))
        return torch.stack(xs), total

    return kernel


class _Kernel:
    """A kernel compiled two ways. Whole populations (up to MAX_STATIC sizes) get a compile
    for their exact size: fully fused, and on 2 threads it scales (83 M individual-steps/s
    at P = 10,000 against 40 on one). Compacted and padded batches get one compile for every
    size, the population dimension (the last) of the first `n_batched` arguments marked
    dynamic: as fast on one thread (41 against 40 M/s) but split into two loops, which cost
    it the second thread (27 M/s on two), and it saves a recompile (5 to 45 s) per size.
    (`dynamic=True` instead would also pass the plant's constants in as arguments rather
    than bake them into the code, and was 2x slower a call.)

    Each compiled function gets its own copy of the code object: torch.compile keeps its
    caches, and its recompile limit, per code object, and all kernels share one source."""

    MAX_STATIC = 4

    def __init__(self, fn, n_batched):
        self.static = torch.compile(_fresh(fn), fullgraph=True, dynamic=False)
        self._dynamic = torch.compile(_fresh(fn), fullgraph=True, dynamic=None)
        self.n_batched, self.sizes = n_batched, set()

    def for_batch(self, size: int, whole: bool):
        """The compiled function for a batch of `size`: static for a whole population."""
        if whole and (size in self.sizes or len(self.sizes) < self.MAX_STATIC):
            self.sizes.add(size)
            return self.static
        return self.dynamic

    def dynamic(self, *args):
        for tensor in args[:self.n_batched]:
            torch._dynamo.maybe_mark_dynamic(tensor, tensor.dim() - 1)
        return self._dynamic(*args)


def _fresh(fn):
    return types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__,
                              fn.__defaults__, fn.__closure__)


_KERNELS: dict = {}  # key -> _Kernel, or None once compiling or running it has failed
_FAILED = object()


def _kernel(kind, plant, network, steps, tensor, extra=()):
    """The cached `_Kernel` for this plant (by class and parameters), network shape, steps,
    dtype and device, with its cache key; None (and the key) after an earlier failure."""
    try:
        params = tuple(sorted(vars(plant).items()))
        hash(params)
    except TypeError:
        params = id(plant)
    shape = (network.n_inputs, network.n_hidden, network.n_outputs, network.output_scale)
    key = (kind, _class_name(plant), params, shape, steps, tuple(extra), tensor.dtype,
           tensor.device)
    if key not in _KERNELS:
        if kind == "cart_pole":
            _KERNELS[key] = _Kernel(_cart_pole_kernel(plant, network, steps), 5)
        else:
            _KERNELS[key] = _Kernel(_arm_kernel(plant, network, extra, steps), 4)
    return key, _KERNELS[key]


def _run_compiled(key, run, stats):
    """`run()`, or `_FAILED` (with a warning, the kernel marked failed) if it raises."""
    try:
        stats.compiled = True
        return run()
    except Exception as error:  # noqa: BLE001 - a compiler failure, of whatever kind
        warnings.warn(f"neuroevo.rollouts.engine: the compiled rollout failed ({type(error).__name__}: "
                      f"{error}); using the eager rollout", RuntimeWarning, stacklevel=3)
        _KERNELS[key] = None
        stats.__init__()
        return _FAILED


def _steps_per_call(steps_per_call):
    steps_per_call = STEPS_PER_CALL if steps_per_call is None else int(steps_per_call)
    if steps_per_call < 1:
        raise ValueError(f"steps_per_call must be at least 1, got {steps_per_call}")
    return steps_per_call


def _check_population(network, genomes, state0, n_inputs, n_outputs, n_state):
    if network.n_inputs != n_inputs or network.n_outputs != n_outputs:
        raise ValueError(f"network must have {n_inputs} inputs and {n_outputs} outputs, got "
                         f"{network.n_inputs} and {network.n_outputs}")
    size = genomes.shape[0]
    if genomes.ndim != 2 or tuple(state0.shape) != (size, n_state):
        raise ValueError(f"state0 must have shape ({size}, {n_state}) to match genomes of "
                         f"shape {tuple(genomes.shape)}, got {tuple(state0.shape)}")
    if state0.dtype != genomes.dtype or state0.device != genomes.device:
        raise ValueError("state0 and genomes must share a dtype and a device")


def _padded(size, *tensors):
    """The tensors with copies of their first row appended, up to `size` rows."""
    return tuple(torch.cat((t, t[:1].expand(size - len(t), *t.shape[1:]))) for t in tensors)


# --- cart-poles -------------------------------------------------------------------------------

class _FusedBatch:
    """The current cart-pole batch in the kernel's layout (state (n, P), `kernel_weights`),
    advanced `steps` at a time by the compiled kernel."""

    def __init__(self, kernel, steps, network, genomes, state0, whole):
        self.kernel, self.steps, self.calls = kernel, steps, 0
        self.step_fn = kernel.for_batch(len(genomes), whole)
        self.hidden_w, self.output_w = kernel_weights(network, genomes)
        self.state = state0.t().contiguous()
        self._budgets = {}

    def _budget(self, n):
        if n not in self._budgets:
            self._budgets[n] = torch.tensor(n, device=self.state.device)
        return self._budgets[n]

    def advance(self, alive, count, n_steps):
        for start in range(0, n_steps, self.steps):
            self.state, alive, count = self.step_fn(
                self.state, alive, count, self.hidden_w, self.output_w,
                self._budget(min(self.steps, n_steps - start)))
            self.calls += 1
        return alive, count

    def keep(self, index):
        self.step_fn = self.kernel.for_batch(len(index), whole=False)
        self.state = self.state[:, index]
        self.hidden_w, self.output_w = self.hidden_w[..., index], self.output_w[..., index]

    def final_state(self):
        return self.state.t()


class _EagerBatch:
    """The current cart-pole batch as (P, n) states and (P, n_weights) genomes, advanced by
    `neuroevo.rollouts.eager.advance`, the loop of `balance_steps`, with the network's `baddbmm`."""

    def __init__(self, plant, network, genomes, state0):
        self.plant, self.network, self.genomes, self.state = plant, network, genomes, state0
        self.calls = 0

    def advance(self, alive, count, n_steps):
        self.calls += n_steps
        policy = lambda state: self.network(self.genomes, state).squeeze(-1)  # noqa: E731
        self.state, alive, count = advance(self.plant, policy, self.state, alive, count, n_steps)
        return alive, count

    def keep(self, index):
        self.state, self.genomes = self.state[index], self.genomes[index]

    def final_state(self):
        return self.state


def balance_steps_fast(
    plant, network, genomes: Tensor, state0: Tensor, max_steps: int, *,
    check_every: int = 50, steps_per_call: int | None = None, shrink: float | None = None,
    compile: bool | None = None, return_state: bool = False, stats: RolloutStats | None = None,
) -> Tensor | tuple[Tensor, Tensor]:
    """Steps each individual of a `BatchedMLP` population survives on a cart-pole, LongTensor
    (P,): `neuroevo.rollouts.eager.balance_steps(plant, lambda s: network(genomes, s).squeeze(-1),
    state0, max_steps)`, computed with the fused compiled step (see the module docstring).

    Args:
        plant: a cart-pole (`step`, `failed`, `n_state`, `dt`, `integrator`).
        network: a `BatchedMLP` with `plant.n_state` inputs and one output.
        genomes: (P, network.n_weights) weights, a row an individual, float32 or float64;
            the rollout runs in their dtype and on their device.
        state0: (P, plant.n_state) start states, of the same dtype and device.
        max_steps: the most steps counted (>= 0).
        check_every: steps between the all-failed tests (each one device-to-host sync),
            rounded up to a multiple of `steps_per_call`; the batch is compacted only then.
        steps_per_call: steps per compiled call (default `STEPS_PER_CALL`).
        shrink: compact the batch to its survivors when that leaves at most this fraction of
            it (default `SHRINK`; 0 never compacts). Only the work changes, not the result.
        compile: None follows NEUROEVO_COMPILE; False forces the eager path.
        return_state: also return each individual's last state before failure (its final
            state when it never failed), (P, n_state), as `balance_steps` holds it.
        stats: a `RolloutStats` to fill in, for tests and benchmarks.
    """
    if max_steps < 0 or check_every < 1:
        raise ValueError(
            f"need max_steps >= 0 and check_every >= 1, got {max_steps}, {check_every}")
    _check_population(network, genomes, state0, plant.n_state, 1, plant.n_state)
    steps_per_call = _steps_per_call(steps_per_call)
    shrink = SHRINK if shrink is None else float(shrink)
    stats = RolloutStats() if stats is None else stats
    genomes, state0, size = genomes.detach(), state0.detach(), len(genomes)
    kernel = None
    if compile_enabled() if compile is None else compile:
        key, kernel = _kernel("cart_pole", plant, network, steps_per_call, genomes)
    if kernel is not None:
        def run():
            # a tiny population is padded with failed copies: no size-1 specialization
            g, s = _padded(ALIGN, genomes, state0) if size < ALIGN else (genomes, state0)
            alive = ~plant.failed(s)
            alive[size:] = False
            check = -(-check_every // steps_per_call) * steps_per_call
            batch = _FusedBatch(kernel, steps_per_call, network, g, s, whole=size >= ALIGN)
            return _run(batch, alive, max_steps, check, shrink, return_state, stats)

        result = _run_compiled(key, run, stats)
        if result is not _FAILED:
            steps, state = result
            return (steps[:size], state[:size]) if return_state else steps[:size]
    steps, state = _run(_EagerBatch(plant, network, genomes, state0), ~plant.failed(state0),
                        max_steps, check_every, shrink, return_state, stats)
    return (steps, state) if return_state else steps


def _survivor_index(alive, n_alive, shrink):
    """Indices of the batch to keep (the `n_alive` survivors first, padded with failed ones up
    to a multiple of ALIGN), or None when compacting would not drop enough of the batch."""
    size = alive.numel()
    target = -(-n_alive // ALIGN) * ALIGN
    if n_alive == 0 or target > shrink * size or target >= size:
        return None
    return torch.argsort((~alive).to(torch.uint8), stable=True)[:target]


def _run(batch, alive, max_steps, check_every, shrink, return_state, stats):
    """The loop: advance `check_every` steps, count the survivors (the one host sync), stop
    when none is left, compact the batch when few are, repeat. Returns the counts and (with
    `return_state`, else None) the states, both in the population's order."""
    small = max_steps < 2**31  # int32 counts are cheaper in the kernel
    count = torch.zeros(alive.shape, dtype=torch.int32 if small else torch.long,
                        device=alive.device)
    counts = states = index = None  # index: where the batch sits in the population
    done, n_alive = 0, int(alive.sum())
    while done < max_steps and n_alive > 0:
        n = min(check_every, max_steps - done)
        alive, count = batch.advance(alive, count, n)
        done += n
        n_alive = int(alive.sum())
        keep = _survivor_index(alive, n_alive, shrink) if done < max_steps else None
        if keep is not None:
            counts, states = _store(counts, states, index, count, batch, return_state)
            index = keep if index is None else index[keep]
            alive, count = alive[keep], count[keep]
            batch.keep(keep)
            stats.batch_sizes.append(len(keep))
    stats.steps, stats.calls = done, batch.calls
    return _store(counts, states, index, count, batch, return_state)


def _store(counts, states, index, count, batch, return_state):
    """Write the batch's counts (and states) into the population's at `index`."""
    state = batch.final_state() if return_state else None
    if index is None:
        return count.to(torch.long, copy=True), state.clone() if return_state else None
    counts[index] = count.long()
    if return_state:
        states[index] = state
    return counts, states


# --- arms -------------------------------------------------------------------------------------

def tracking_error_fast(
    plant, network, genomes: Tensor, q_desired: Tensor, qd_desired: Tensor, state0: Tensor,
    n_steps: int, *, torque_scale: float | Sequence[float] = 1.0,
    steps_per_call: int | None = None, compile: bool | None = None,
    stats: RolloutStats | None = None,
) -> Tensor:
    """Integrated squared tracking error of each individual of a `BatchedMLP` population on an
    arm, (P,): `neuroevo.rollouts.eager.tracking_error(plant, policy, q_desired, qd_desired, state0,
    n_steps)` with the policy e -> network(genomes, e) * torque_scale (one torque per joint;
    squeezed to (P,) for one joint), computed with the fused compiled step. +inf for an
    individual whose trajectory goes non-finite.

    Args:
        plant: an arm with J joints (state (q, q_dot), 2 J wide; `step`, `dt`, `integrator`).
        network: a `BatchedMLP` with 2 J inputs (the errors e, e_dot) and J outputs.
        genomes: (P, network.n_weights), float32 or float64; state0: (P, 2 J), alike.
        q_desired, qd_desired: the path (n_steps, J) at t_k = k plant.dt.
        torque_scale: N m per unit of network output, one number or one per joint.
        steps_per_call, compile, stats: as in `balance_steps_fast`.
    """
    n_joints = plant.n_state // 2
    _check_population(network, genomes, state0, 2 * n_joints, n_joints, plant.n_state)
    scale = (float(torque_scale),) * n_joints if isinstance(torque_scale, (int, float)) else \
        tuple(float(s) for s in torque_scale)
    if len(scale) != n_joints:
        raise ValueError(f"torque_scale needs 1 or {n_joints} values, got {len(scale)}")
    steps_per_call = _steps_per_call(steps_per_call)
    stats = RolloutStats() if stats is None else stats
    genomes, state0, size = genomes.detach(), state0.detach(), len(genomes)
    kernel = None
    if compile_enabled() if compile is None else compile:
        key, kernel = _kernel("arm", plant, network, steps_per_call, genomes, scale)
    if kernel is not None:
        def run():
            return _fused_tracking(kernel, steps_per_call, network, genomes, state0,
                                   q_desired, qd_desired, n_steps, stats)[:size]

        result = _run_compiled(key, run, stats)
        if result is not _FAILED:
            return result
    stats.steps = stats.calls = n_steps
    scale_t = torch.tensor(scale, dtype=genomes.dtype, device=genomes.device)

    def policy(errors):
        torques = network(genomes, errors) * scale_t
        return torques.squeeze(-1) if n_joints == 1 else torques

    return tracking_error(plant, policy, q_desired, qd_desired, state0, n_steps)


def _fused_tracking(kernel, steps, network, genomes, state0, q_desired, qd_desired, n_steps,
                    stats):
    n_joints = state0.shape[1] // 2
    expected = (n_steps, n_joints)
    if tuple(q_desired.shape) != expected or tuple(qd_desired.shape) != expected:
        raise ValueError(f"q_desired and qd_desired must have shape {expected}, "
                         f"got {tuple(q_desired.shape)} and {tuple(qd_desired.shape)}")
    step_fn = kernel.for_batch(len(genomes), whole=len(genomes) >= ALIGN)
    if len(genomes) < ALIGN:
        genomes, state0 = _padded(ALIGN, genomes, state0)
    calls = -(-n_steps // steps)
    # the path, padded to whole calls (the padding rows are masked off by the budget)
    q_path, qd_path = (torch.cat((p.to(state0), p.new_zeros(calls * steps - n_steps, n_joints)
                                  .to(state0))) for p in (q_desired, qd_desired))
    hidden_w, output_w = kernel_weights(network, genomes)
    state = state0.t().contiguous()
    total = torch.zeros(len(genomes), dtype=state0.dtype, device=state0.device)
    budgets = {}
    for call in range(calls):
        n = min(steps, n_steps - call * steps)
        if n not in budgets:
            budgets[n] = torch.tensor(n, device=state0.device)
        rows = slice(call * steps, (call + 1) * steps)
        state, total = step_fn(state, total, hidden_w, output_w, q_path[rows], qd_path[rows],
                               budgets[n])
    stats.steps, stats.calls = n_steps, calls
    finite = torch.isfinite(total) & torch.isfinite(state).all(0)
    return torch.where(finite, total, torch.full_like(total, math.inf))
