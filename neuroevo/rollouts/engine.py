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
import tempfile
import time
import traceback
import types
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor
from torch._higher_order_ops.while_loop import while_loop

from neuroevo.rollouts.columns import SplitColumns
from neuroevo.rollouts.eager import advance, tracking_error

COMPILE_ENV = "NEUROEVO_COMPILE"
COMPILE_LOG_ENV = "NEUROEVO_COMPILE_LOG"  # where a compile failure's full text goes
STEPS_PER_CALL = 5  # steps unrolled in one compiled call
SHRINK = 0.5  # compact the cart-pole batch when at most this fraction of it is alive
MAX_CHECK = 1600  # the longest interval between survivor counts, in steps
ALIGN = 16  # compacted and tiny batches are padded to a multiple of this many individuals
ROLLOUTS = ("eager", "fused")  # the tasks' `rollout` setting: neuroevo.rollouts.eager, or this engine

def compile_enabled() -> bool:
    """False when NEUROEVO_COMPILE is "0", "false", "no" or "off", or torch has no compiler."""
    flag = os.environ.get(COMPILE_ENV, "1").strip().lower()
    return flag not in ("0", "false", "no", "off") and hasattr(torch, "compile")


def compile_log_path() -> Path:
    """The file a compile failure is written to: $NEUROEVO_COMPILE_LOG (a run sets it to its
    folder's compile.log), else neuroevo-compile.log in the temporary directory."""
    return Path(os.environ.get(COMPILE_LOG_ENV) or Path(tempfile.gettempdir()) / "neuroevo-compile.log")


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


# --- the kernels ------------------------------------------------------------------------------
# Each runs the closed loop of the plant's own `step` (and `failed`) and the controller's own
# forward inside one compiled `while_loop`: `steps` steps unrolled per iteration, iterations
# until `n_steps` are done (or, for the cart-poles, nobody is left), so a call costs one
# launch for hundreds of steps. The state travels as its columns, the graph pass of
# `neuroevo.rollouts.columns` splits every (P, n) intermediate into them, and the whole loop
# body becomes one loop over the population. Sub-steps past `n_steps` change nothing.

def _columns(state):
    """The state's columns as separate tensors (a loop's outputs may not alias each other)."""
    return tuple(c.clone() for c in state.unbind(-1))


def _controller(network):
    """(weights of a batch, forward(weights, x)): the controller's kernel form where it has
    one (`BatchedMLP.kernel_weights`/`kernel_forward`), else its own call on the genomes."""
    if hasattr(network, "kernel_forward"):
        return network.kernel_weights, network.kernel_forward
    return (lambda genomes: (genomes,)), (lambda weights, x: network(weights[0], x))


def _cart_pole_kernel(plant, network, steps):
    forward = _controller(network)[1]

    def kernel(columns, alive, count, weights, n_steps):
        def cond(i, columns, alive, count):
            return (i * steps < n_steps) & alive.any()

        def body(i, columns, alive, count):
            state = torch.stack(columns, -1)
            for j in range(steps):
                nxt = plant.step(state, forward(weights, state).squeeze(-1))
                active = i * steps + j < n_steps
                stepped = alive & ~plant.failed(nxt) & active  # took the step and survived it
                alive = stepped | (alive & ~active)
                count = count + stepped
                state = torch.where(stepped.unsqueeze(-1), nxt, state)
            return i + 1, _columns(state), alive, count

        start = torch.zeros((), dtype=torch.int64, device=alive.device)
        _, columns, alive, count = while_loop(cond, body, (start, columns, alive, count))
        return columns, alive, count

    return kernel


def _arm_kernel(plant, network, torque_scale, steps):
    """`tracking_error`'s step: errors against the path rows of `q_path`/`qd_path`, their
    squares integrated into `total`, the torques, the step."""
    forward, dt, n_joints = _controller(network)[1], plant.dt, len(torque_scale)

    def kernel(columns, total, weights, q_path, qd_path, n_steps):
        def cond(i, columns, total):
            return i * steps < n_steps

        def body(i, columns, total):
            state = torch.stack(columns, -1)
            for j in range(steps):
                row = i * steps + j
                q, qd = (path.index_select(0, row.view(1)) for path in (q_path, qd_path))
                errors = torch.cat((q - state[..., :n_joints], qd - state[..., n_joints:]), -1)
                torques = forward(weights, errors) * torch.tensor(
                    torque_scale, dtype=state.dtype, device=state.device)
                nxt = plant.step(state, torques.squeeze(-1) if n_joints == 1 else torques)
                active = row < n_steps
                total = torch.where(active, total + errors.square().sum(-1) * dt, total)
                state = torch.where(active, nxt, state)
            return i + 1, _columns(state), total

        start = torch.zeros((), dtype=torch.int64, device=total.device)
        _, columns, total = while_loop(cond, body, (start, columns, total))
        return columns, total

    return kernel


class _Kernel:
    """A kernel compiled two ways. Whole populations (up to MAX_STATIC sizes) get a compile
    for their exact size, which is fully fused and uses every thread; compacted and padded
    batches get one compile for every size, the population dimension of their arguments
    marked dynamic, which saves a recompile per size. Both run the graph pass of
    `neuroevo.rollouts.columns`. A population under SMALL runs on one thread: below it
    the threads cost more to start and join each iteration than they save.

    Each compiled function gets its own copy of the code object: torch.compile keeps its
    caches, and its recompile limit, per code object, and all kernels share one source."""

    MAX_STATIC = 4
    SMALL = 1024

    def __init__(self, fn, size):
        options = {"post_grad_custom_pre_pass": SplitColumns()}
        static = dict(options, **({"cpp.threads": 1} if size < self.SMALL else {}))
        self.static = torch.compile(_fresh(fn), fullgraph=True, dynamic=False, options=static)
        self._dynamic = torch.compile(_fresh(fn), fullgraph=True, dynamic=None, options=options)
        self.sizes = set()

    def for_batch(self, size: int, whole: bool):
        """The compiled function for a batch of `size`: static for a whole population."""
        if whole and (size in self.sizes or len(self.sizes) < self.MAX_STATIC):
            self.sizes.add(size)
            return self.static
        return self.dynamic

    def dynamic(self, columns, *args):
        """The dynamic compile; the batch is the first dimension of the state's columns and
        of the per-individual tensors after them, the last of the weights."""
        tensors = [(c, 0) for c in columns] + [(t, 0) for t in args if isinstance(t, Tensor)]
        weights = next(a for a in args if isinstance(a, tuple))
        for tensor, dim in tensors + [(w, w.dim() - 1) for w in weights]:
            torch._dynamo.maybe_mark_dynamic(tensor, dim)
        return self._dynamic(columns, *args)


def _fresh(fn):
    return types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__,
                              fn.__defaults__, fn.__closure__)


_KERNELS: dict = {}  # key -> _Kernel, or None once compiling or running it has failed
_FAILED = object()


def _kernel(kind, plant, network, steps, tensor, size, extra=()):
    """The cached `_Kernel` for this plant (by class and parameters), controller, steps,
    dtype and device, with its cache key; None (and the key) after an earlier failure."""
    key = (kind, _identity(plant), _identity(network), steps, tuple(extra), tensor.dtype,
           tensor.device, size < _Kernel.SMALL)
    if key not in _KERNELS:
        make = _cart_pole_kernel(plant, network, steps) if kind == "cart_pole" else \
            _arm_kernel(plant, network, extra, steps)
        _KERNELS[key] = _Kernel(make, size)
    return key, _KERNELS[key]


def _identity(obj):
    """An object's class and settings (its attributes, where they are hashable), else its id."""
    try:
        settings = tuple(sorted(vars(obj).items()))
        hash(settings)
    except TypeError:
        settings = id(obj)
    return f"{type(obj).__module__}.{type(obj).__qualname__}", settings


def _run_compiled(key, run, stats):
    """`run()`, or `_FAILED` if it raises: the kernel is marked failed, the error and its
    full text go to the compile log, and one line of warning names the log."""
    try:
        stats.compiled = True
        return run()
    except Exception as error:  # noqa: BLE001 - a compiler failure, of whatever kind
        log = compile_log_path()
        with open(log, "a", encoding="utf-8") as out:
            out.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} kernel {key}\n")
            out.write("".join(traceback.format_exception(error)))
        first_line = (str(error).strip().splitlines() or [""])[0][:200]
        warnings.warn(f"neuroevo.rollouts.engine: compiling the rollout failed "
                      f"({type(error).__name__}: {first_line}); using the eager rollout; the "
                      f"compiler's output is in {log}", RuntimeWarning, stacklevel=3)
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
    """The current cart-pole batch in the kernel's layout (the state's columns, the
    controller's `kernel_weights`), advanced by the compiled kernel, one call per advance."""

    def __init__(self, kernel, network, genomes, state0, whole):
        self.kernel, self.calls = kernel, 0
        self.step_fn = kernel.for_batch(len(genomes), whole)
        self.weights = _controller(network)[0](genomes)
        self.columns = tuple(c.clone() for c in state0.unbind(-1))

    def advance(self, alive, count, n_steps):
        n = torch.tensor(n_steps, device=alive.device)
        self.columns, alive, count = self.step_fn(self.columns, alive, count, self.weights, n)
        self.calls += 1
        return alive, count

    def keep(self, index):
        self.step_fn = self.kernel.for_batch(len(index), whole=False)
        self.columns = tuple(c[index] for c in self.columns)
        self.weights = tuple(w[..., index] for w in self.weights)

    def final_state(self):
        return torch.stack(self.columns, -1)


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
        key, kernel = _kernel("cart_pole", plant, network, steps_per_call, genomes, size)
    if kernel is not None:
        def run():
            # a tiny population is padded with failed copies: no size-1 specialization
            g, s = _padded(ALIGN, genomes, state0) if size < ALIGN else (genomes, state0)
            alive = ~plant.failed(s)
            alive[size:] = False
            check = -(-check_every // steps_per_call) * steps_per_call
            batch = _FusedBatch(kernel, network, g, s, whole=size >= ALIGN)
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
    when none is left, compact the batch when few are, repeat with twice the interval (up to
    MAX_CHECK steps). Returns the counts and (with
    `return_state`, else None) the states, both in the population's order."""
    small = max_steps < 2**31  # int32 counts are cheaper in the kernel
    count = torch.zeros(alive.shape, dtype=torch.int32 if small else torch.long,
                        device=alive.device)
    counts = states = index = None  # index: where the batch sits in the population
    done, n_alive, interval = 0, int(alive.sum()), check_every
    while done < max_steps and n_alive > 0:
        n = min(interval, max_steps - done)
        interval = min(2 * interval, max(check_every, MAX_CHECK))  # most fail early: test often then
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
        key, kernel = _kernel("arm", plant, network, steps_per_call, genomes, size, scale)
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
    rows = -(-n_steps // steps) * steps
    # the path, padded to whole iterations (the padding rows are masked off by n_steps)
    q_path, qd_path = (torch.cat((p.to(state0), p.new_zeros(rows - n_steps, n_joints).to(state0)))
                       for p in (q_desired, qd_desired))
    total = torch.zeros(len(genomes), dtype=state0.dtype, device=state0.device)
    columns, total = step_fn(tuple(c.clone() for c in state0.unbind(-1)), total,
                             _controller(network)[0](genomes), q_path, qd_path,
                             torch.tensor(n_steps, device=state0.device))
    stats.steps, stats.calls = n_steps, 1
    finite = torch.isfinite(total) & torch.isfinite(torch.stack(columns)).all(0)
    return torch.where(finite, total, torch.full_like(total, math.inf))
