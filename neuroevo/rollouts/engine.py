"""The compiled rollout: a population's whole closed loop in one compiled loop.

- `balance_steps_compiled(plant, network, genomes, state0, max_steps)` returns what
  `neuroevo.rollouts.eager.balance_steps(plant, lambda s: network(genomes, s).squeeze(-1), state0,
  max_steps)` returns: the paper's cart-pole fitness, in steps.
- `tracking_error_compiled(plant, network, genomes, q_desired, qd_desired, state0, n_steps,
  torque_scale=...)` returns what `neuroevo.rollouts.eager.tracking_error` returns for the policy
  e -> network(genomes, e) * torque_scale: the integral of the arm fitness, eq. (20).

`plant` is any plant of the plant protocol (`plants.ODEPlant`: `step`, and for the
cart-poles `failed`), built in or a user's: the compiled rollout calls the plant's own `step`
and `failed`, so the physics is stated once, in the plant's `_derivative`. `network` is a
`neuroevo.controllers.Controller`, called through its compiled form (`kernel_layout`,
`kernel_forward`; a controller with memory has the loop carry its memory columns beside the
state's, from `initial_memory` at the start, compacted and padded with them); `genomes` is its
(P, n_weights) population.

How it is fast (docs/design.md, section 4: at the paper's population of 100 the cost is per
call, not per row):

- The loop is `torch._higher_order_ops.while_loop` inside one `torch.compile`d function, so one
  Python call runs hundreds of steps; each iteration unrolls `STEPS_PER_CALL` derivative
  evaluations' worth of steps (5 Euler steps, 1 RK4 step: the compile time grows with the
  unrolled graph). The cart-pole loop also stops once nobody is alive.
- The plants and controllers are written on (P, n) tensors; the graph pass of
  `neuroevo.rollouts.columns` rewrites the traced graph so that every (P, n) intermediate
  becomes n (P,) columns, and the loop body compiles into one vectorized loop over the
  population. `BatchedMLP.kernel_forward` is the network as explicit sums (a batched matrix
  product would be a library call each step) with an inlined float32 exp.
- A batch of at least COMPACT_FROM rows is compacted to its survivors (padded to a multiple of
  ALIGN) when that drops at least half of it, so failed individuals stop costing work: the
  host counts its survivors after 50 steps, then 100, 200, ... (up to MAX_CHECK). A smaller
  batch runs its whole rollout in one call.
- Compiles: below `_Kernel.SMALL` rows (one thread, where starting threads costs more than
  it saves) every batch runs one kernel built ahead of time with a dynamic number of rows
  (`neuroevo.rollouts.packaged`). A larger population runs a torch.compile kernel compiled for
  its size, whose threads are chosen each rollout: one a core that no other process holds then
  (`free_cores`, `on_free_cores`); a smaller batch (the
  champion's one-row test) is padded to a compiled size at most `_Kernel.PAD_TO` times larger;
  compacted batches run one compile for any size. Inductor's on-disk cache keeps that
  compiled code for later processes.

`neuroevo bench` measures the rates on the machine at hand. A one-thread kernel is built
ahead of time into a package that later processes load with no trace
(`neuroevo.rollouts.packaged`); a torch.compile kernel's first call in a process traces the loop
again even when inductor's cache holds its code (`kernel_layer` keeps that trace one op per
input, not per input and unit); a cold compile takes tens of seconds either way.

Agreement with the eager path: the same operations in the same order, but compiled code
computes sin, cos and exp with other routines than eager torch, and the network's activation as
2 / (1 + e^-a) - 1 rather than tanh(a / 2), so states agree to round-off, not to the bit. The
failure steps are then identical unless the closed loop amplifies round-off, as the paper's
random high-gain controllers (weights in [-10, 10]) do: there a few-ulp difference can move a
failure by some steps, as running the eager code on another CPU or perturbing one weight by an
ulp would (`neuroevo bench`'s agreement rows). The two-link arm's tracking error on a random
population is as sensitive (`tests/test_engine.py` pins it).

Compilation is skipped and the plain eager path used instead (the network's `baddbmm` and
the plant's own `step`, exactly `balance_steps`'s and `tracking_error`'s arithmetic) when
the environment variable NEUROEVO_COMPILE is "0" (or "false", "no", "off"), when
`compile=False` is passed, or when compiling or running the compiled kernel fails: then one
line of warning names the log file that holds the compiler's whole output
(`compile_log_path()`), and the failure is remembered (no retry in the process).
"""
from __future__ import annotations

import contextlib
import functools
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

from neuroevo.progress import LOGGER
from neuroevo.rollouts.eager import ControllerPolicy, advance, tracking_error

COMPILE_ENV = "NEUROEVO_COMPILE"
COMPILE_LOG_ENV = "NEUROEVO_COMPILE_LOG"  # where a compile failure's full text goes
STEPS_PER_CALL = 5  # derivative evaluations unrolled in one loop iteration
SHRINK = 0.5  # compact the cart-pole batch when at most this fraction of it is alive
COMPACT_FROM = 512  # ... if it has at least this many rows (compiled; eager: always)
MAX_CHECK = 1600  # the longest interval between survivor counts, in steps
PROC = Path("/proc")  # where `others_running` reads the machine's and this process's threads
ALIGN = 16  # compacted and tiny batches are padded to a multiple of this many individuals
ROLLOUTS = ("eager", "compiled")  # the tasks' rollouts: neuroevo.rollouts.eager, or this module
# a task's `rollout` setting: one of them, or "auto", which `chosen_rollout` resolves
ROLLOUT_SETTINGS = ("auto", *ROLLOUTS)
# an old value of `rollout` -> its name now, which a recipe is told to write instead
RENAMED_ROLLOUTS = {"fused": "compiled"}


def chosen_rollout(rollout, evaluations, compile_from):
    """The rollout a task runs: ``rollout`` itself, or for ``"auto"`` "compiled" where the run's
    budget of ``evaluations`` (population size x generations; None when unknown) is at least
    ``compile_from``, and "eager" below it, where the compile (tens of seconds the first time on a
    machine, seconds from the cache) costs more than it saves. A function of the recipe alone, so
    a run and its resume with the same budget run the same rollout and stay bit-identical."""
    if rollout != "auto":
        return rollout
    return "compiled" if evaluations is None or evaluations >= compile_from else "eager"


def compile_enabled() -> bool:
    """False when NEUROEVO_COMPILE is "0", "false", "no" or "off"."""
    return os.environ.get(COMPILE_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


def compile_log_path() -> Path:
    """The file a compile failure is written to: $NEUROEVO_COMPILE_LOG (`neuroevo run` sets it
    to its run or study folder's compile.log), else neuroevo-compile.log in the temporary
    directory."""
    return Path(os.environ.get(COMPILE_LOG_ENV) or Path(tempfile.gettempdir()) / "neuroevo-compile.log")


class RolloutStats:
    """What one compiled rollout (or its eager fallback) did: `steps` simulated (for the
    cart-poles the loop's length: until the last failure's iteration, check or `max_steps`),
    `calls` of the step function (compiled calls, or eager steps), `batch_sizes` after each
    compaction, and whether the compiled kernel ran (`compiled`)."""

    def __init__(self):
        self.steps, self.calls, self.batch_sizes, self.compiled = 0, 0, [], False

    def __repr__(self):
        return (f"RolloutStats(steps={self.steps}, calls={self.calls}, "
                f"batch_sizes={self.batch_sizes}, compiled={self.compiled})")


# --- the kernels ------------------------------------------------------------------------------
# Each runs the closed loop of the plant's own `step` (and `failed`) and the controller's own
# forward inside one compiled `while_loop`: `steps` steps unrolled per iteration, iterations
# until `n_steps` are done (or, for the cart-poles, nobody is left), so a call costs one
# launch for hundreds of steps. The state travels as its columns, followed by the columns of
# the controller's memory (none for a feed-forward controller); the graph pass of
# `neuroevo.rollouts.columns` splits every (P, n) intermediate into columns, and the whole loop
# body becomes one loop over the population. Sub-steps past `n_steps` change nothing.

def _columns(state):
    """The state's columns as separate tensors (a loop's outputs may not alias each other)."""
    return tuple(c.clone() for c in state.unbind(-1))


def _loop_columns(network, state0):
    """The loop's columns at the start: the state's, then the controller's initial memory's."""
    memory = network.initial_memory(len(state0), state0.dtype, state0.device)
    return _columns(torch.cat((state0, memory), -1))


def _cart_pole_kernel(plant, network, steps):
    controller, n_state = network.kernel_forward, plant.n_state

    def kernel(columns, alive, count, weights, n_steps):
        def cond(i, columns, alive, count):
            return (i * steps < n_steps) & alive.any()

        def body(i, columns, alive, count):
            state, memory = torch.stack(columns[:n_state], -1), columns[n_state:]
            for j in range(steps):
                u, next_memory = controller(weights, memory, state)
                nxt = plant.step(state, u.squeeze(-1))
                active = i * steps + j < n_steps
                stepped = alive & ~plant.failed(nxt) & active  # took the step and survived it
                alive = stepped | (alive & ~active)
                count = count + stepped
                state = torch.where(stepped.unsqueeze(-1), nxt, state)
                memory = tuple(torch.where(stepped, m, old) for m, old in zip(next_memory, memory))
            return i + 1, _columns(state) + memory, alive, count

        start = torch.zeros((), dtype=torch.int64, device=alive.device)
        iterations, columns, alive, count = while_loop(cond, body, (start, columns, alive, count))
        return columns, alive, count, iterations

    return kernel


def _arm_kernel(plant, network, torque_scale, steps):
    """`tracking_error`'s step: errors against the path rows of `q_path`/`qd_path`, their
    squares integrated into `total`, the torques, the step."""
    controller, dt, n_joints = network.kernel_forward, plant.dt, len(torque_scale)

    def kernel(columns, total, weights, q_path, qd_path, n_steps):
        # made outside the loop: torch.export cannot lift a tensor created inside its body
        scale = torch.tensor(torque_scale, dtype=total.dtype, device=total.device)

        def cond(i, columns, total):
            return i * steps < n_steps

        def body(i, columns, total):
            state, memory = torch.stack(columns[:2 * n_joints], -1), columns[2 * n_joints:]
            for j in range(steps):
                row = i * steps + j
                q, qd = (path.index_select(0, row.view(1)) for path in (q_path, qd_path))
                errors = torch.cat((q - state[..., :n_joints], qd - state[..., n_joints:]), -1)
                y, next_memory = controller(weights, memory, errors)
                torques = y * scale
                nxt = plant.step(state, torques.squeeze(-1) if n_joints == 1 else torques)
                active = row < n_steps
                total = torch.where(active, total + errors.square().sum(-1) * dt, total)
                state = torch.where(active, nxt, state)
                memory = tuple(torch.where(active, m, old) for m, old in zip(next_memory, memory))
            return i + 1, _columns(state) + memory, total

        start = torch.zeros((), dtype=torch.int64, device=total.device)
        _, columns, total = while_loop(cond, body, (start, columns, total))
        return columns, total

    return kernel


class _Kernel:
    """A kernel, compiled one of three ways. Below SMALL rows, where threads cost more to start
    and join each iteration than they save, one package built ahead of time serves every batch
    (`package`). From SMALL rows on, torch.compile, its thread count left to the rollout
    (`on_free_cores`): whole populations (up to MAX_STATIC sizes) get a compile for
    their exact size, which inductor fuses whole and runs on the rollout's threads; compacted
    and padded batches get one compile for every size, the population dimension of their
    arguments marked dynamic, which saves a recompile per size. All run the graph pass of
    `neuroevo.rollouts.columns`.

    A float64 kernel on an AVX-512 CPU is built for AVX2 (`float64_simdlen`).

    Each compiled function gets its own copy of the code object: torch.compile keeps its
    caches, and its recompile limit, per code object, and all kernels share one source."""

    MAX_STATIC = 4
    SMALL = 1024
    PAD_TO = 128

    def __init__(self, fn, size, dtype, name, identity, batch_tensors):
        # while_loop graphs are left out of inductor's on-disk graph cache unless marked; the
        # cache key hashes the loop's subgraphs, so a changed plant or controller is a new key
        options = {"unsafe_marked_cacheable_functions":
                   {"torch.ops.higher_order.while_loop": torch.__version__},
                   # inductor tests every SIMD set the CPU reports by building and loading a
                   # probe library, seconds in every process. Trust the CPU's flags; a
                   # compiler that cannot target them fails the compile, and the eager
                   # fallback runs
                   "cpp.vec_isa_ok": True,
                   # the loop runs in inductor's Python wrapper, which checks the size, stride
                   # and alignment of every loop-carried tensor each iteration, a large part of
                   # a small batch's time. This module makes those tensors itself, and
                   # dynamo's guards check its inputs
                   "size_asserts": False, "alignment_asserts": False, "scalar_asserts": False,
                   # inductor fuses at most max_fusion_size (64) nodes into one loop; a loop
                   # body of several unrolled steps has hundreds, which then ran as several
                   # loops with (P,) buffers between them. One loop for the whole body: the
                   # same arithmetic, bit for bit, and fewer passes over memory
                   "max_fusion_size": 4096}
        # a threaded kernel takes its thread count from OpenMP when it runs (dynamic_threads),
        # so that each rollout can run on the cores free then (`on_free_cores`)
        self.small = size < self.SMALL
        options["cpp.threads"] = 1 if self.small else len(os.sched_getaffinity(0))
        if not self.small:
            options["cpp.dynamic_threads"] = True
        simdlen = float64_simdlen(dtype)
        if simdlen is not None:
            options["cpp.simdlen"] = simdlen
        self.fn, self.options, self.identity = fn, options, identity
        # the kernel's arguments: the columns, `batch_tensors` tensors of a row each, the
        # weights (a row a column), then tensors the batch does not change
        self.batch_tensors = batch_tensors
        self.sizes, self.name, self._dynamic_ready = set(), name, False

    # made on first use: torch.compile's set-up imports dynamo, seconds that a process whose
    # kernels all come from packages is spared
    @functools.cached_property
    def static(self):
        return torch.compile(_fresh(self.fn), fullgraph=True, dynamic=False, options=self.compile_options())

    @functools.cached_property
    def _dynamic(self):
        return torch.compile(_fresh(self.fn), fullgraph=True, dynamic=None, options=self.compile_options())

    def compile_options(self):
        """The options with the graph pass of `neuroevo.rollouts.columns`, imported here: it
        imports inductor's compiler, seconds that a process which never compiles is spared."""
        from neuroevo.rollouts.columns import SplitColumns

        return {**self.options, "post_grad_custom_pre_pass": SplitColumns()}

    def for_batch(self, size: int):
        """(compiled function, rows) for a population of `size`, padded to `rows` >= `size`
        rows (at least ALIGN: no size-1 specialization). Below SMALL rows, the kernel's package
        (`package`), which serves every size. Else the static compile of a size already
        compiled, or of one at most PAD_TO times as large (so the champion's one-row test
        reuses the population's kernel), else of a new size, or the dynamic compile once
        MAX_STATIC sizes are taken."""
        if self.package is not None:
            return self.package, max(size, ALIGN)
        fits = [n for n in self.sizes if size <= n <= max(self.PAD_TO * size, ALIGN)]
        if fits:
            return self.static, min(fits)
        if len(self.sizes) < self.MAX_STATIC:
            rows = max(size, ALIGN)
            self.sizes.add(rows)
            return _announced(self.static, f"{self.name}, {rows} rows"), rows
        return self.dynamic, max(size, ALIGN)

    @functools.cached_property
    def package(self):
        """On one thread (below SMALL rows), the kernel built ahead of time with a dynamic
        batch dimension (`neuroevo.rollouts.packaged`), which later processes load at once and
        which serves every batch below SMALL rows, compacted ones too; None above, or where
        the kernel cannot be named by its code and settings alone."""
        from neuroevo.rollouts.packaged import PackagedKernel, package_identity

        if not self.small or package_identity(*self.identity[1:3]) is None:
            return None
        return PackagedKernel(self.fn, self.identity, self.batch_tensors, self.options, self.compile_options,
                              f"{self.name}, any number of rows up to {self.SMALL - 1}", ALIGN, self.SMALL - 1)

    def compacted(self):
        """The function for a compacted batch: the package, else the dynamic compile."""
        return self.package if self.package is not None else self.dynamic

    def dynamic(self, columns, *args):
        """The dynamic compile; the batch is the first dimension of the state's columns and
        of the per-individual tensors after them, the last of the weights."""
        rows = len(columns[0])
        tensors = [(c, 0) for c in columns] + [
            (t, 0) for t in args if isinstance(t, Tensor) and t.dim() > 0 and len(t) == rows]
        weights = next(a for a in args if isinstance(a, tuple))
        for tensor, dim in tensors + [(w, w.dim() - 1) for w in weights]:
            torch._dynamo.maybe_mark_dynamic(tensor, dim)
        if self._dynamic_ready:
            return self._dynamic(columns, *args)
        self._dynamic_ready = True
        return _announced(self._dynamic, f"{self.name}, any number of rows")(columns, *args)


def _announced(compiled, what):
    """``compiled``, its first call (where it compiles, or loads its code from inductor's cache)
    announced on the ``neuroevo`` logger, and how long it took."""
    def call(*args):
        from torch._inductor.runtime.cache_dir_utils import cache_dir

        LOGGER.info(f"preparing the compiled rollout ({what}): compiled once, then loaded "
                    f"from the cache in {cache_dir()}")
        begun = time.perf_counter()
        result = compiled(*args)
        LOGGER.info(f"compiled rollout ready in {time.perf_counter() - begun:.1f} s")
        return result

    return call


@contextlib.contextmanager
def on_free_cores(kernel):
    """Runs a threaded kernel (`_Kernel`, SMALL rows or more) on one thread a core that no other
    process is running on now (`free_cores`), torch's thread count restored after; a one-thread
    kernel as it is. A thread whose core another process holds makes every loop iteration's join
    wait for the scheduler, slower than one thread alone; and the load changes while a run
    goes on, so the count is read at each rollout, not fixed when the kernel compiles. The
    results do not depend on it: every row is computed alone."""
    if kernel.small:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(free_cores())
    try:
        yield
    finally:
        torch.set_num_threads(before)


def free_cores(samples=3):
    """The cores of this process (its CPU affinity) that no other process is running on now:
    the median over ``samples`` readings, 1 ms apart, of `others_running`; at least 1, and all
    of them where /proc is not there."""
    cores = len(os.sched_getaffinity(0))
    try:
        others = []
        for _ in range(samples):
            others.append(others_running())
            time.sleep(0.001)
    except (OSError, ValueError, IndexError):
        return cores
    return max(1, min(cores, cores - sorted(others)[samples // 2]))


def others_running():
    """The threads of other processes running or ready to run now: those that /proc/loadavg
    counts, less this process's own (its OpenMP threads spin a while after a threaded kernel
    returns, and must not count as another process's load)."""
    machine = int((PROC / "loadavg").read_text().split()[3].split("/")[0])
    own = sum(stat.read_text().rsplit(")", 1)[1].split()[0] == "R" for stat in (PROC / "self/task").glob("*/stat"))
    return max(0, machine - own)


def float64_simdlen(dtype, capability=None):
    """256 (AVX2) for a float64 kernel where torch runs AVX-512 code, else None (inductor's
    default). Inductor vectorizes every loop at float32's lane count, so with AVX-512 each
    float64 value of the loop body is a pair of 512-bit registers, and the body spends most of
    its instructions spilling them around the calls of sin, cos and exp; AVX2's pairs of
    256-bit registers spill less (docs/design.md, section 4; `neuroevo bench` measures it). The
    results are the same bits: inductor's sin, cos and exp are SLEEF's, which computes the
    same values on AVX2 and AVX-512 (tests/test_engine.py compares 600,005 arguments), and the
    rest is IEEE arithmetic."""
    capability = capability or torch.backends.cpu.get_cpu_capability()
    return 256 if dtype == torch.float64 and capability.startswith("AVX512") else None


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
        name = f"{type(plant).__name__} with {type(network).__name__}, {str(tensor.dtype).removeprefix('torch.')}"
        _KERNELS[key] = _Kernel(make, size, tensor.dtype, name, (kind, plant, network, (steps, tuple(extra))),
                                2 if kind == "cart_pole" else 1)  # (alive, count), or (total,)
    return key, _KERNELS[key]


def _identity(obj):
    """An object's class and settings (its attributes, where they are hashable), else its id."""
    try:
        settings = tuple(sorted(vars(obj).items()))
        hash(settings)
    except TypeError:
        settings = id(obj)
    return f"{type(obj).__module__}.{type(obj).__qualname__}", settings


def _run_compiled(key, kernel, run, stats):
    """`run()` on the kernel's threads (`on_free_cores`), or `_FAILED` if it raises: the kernel
    is marked failed, the error and its full text go to the compile log, and one line of
    warning names the log."""
    try:
        stats.compiled = True
        # the inputs are detached, so grad mode changes nothing but the guards: always off, one
        # trace (a run's fitness is evaluated under the optimizer's no_grad, its champion test not)
        with torch.no_grad(), on_free_cores(kernel):
            return run()
    except Exception as error:  # noqa: BLE001 - a compiler failure, of whatever kind
        log = compile_log_path()
        log.parent.mkdir(parents=True, exist_ok=True)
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


def _steps_per_call(steps_per_call, plant):
    """The steps unrolled in one loop iteration: given, or STEPS_PER_CALL derivative evaluations'
    worth (5 Euler steps, one RK4 step), since the compile time grows with the unrolled graph."""
    steps_per_call = max(1, STEPS_PER_CALL // plant.derivative_evaluations) if steps_per_call is None else \
        int(steps_per_call)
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
    if all(len(t) == size for t in tensors):
        return tensors
    return tuple(torch.cat((t, t[:1].expand(size - len(t), *t.shape[1:]))) for t in tensors)


# --- cart-poles -------------------------------------------------------------------------------

class _CompiledBatch:
    """The current cart-pole batch in the kernel's layout (the state's columns and the
    controller's memory columns, the controller's `kernel_layout`), advanced by the compiled
    kernel, one call per advance."""

    def __init__(self, kernel, step_fn, steps, network, genomes, state0):
        self.kernel, self.step_fn, self.steps, self.calls = kernel, step_fn, steps, 0
        self.weights = network.kernel_layout(genomes)
        self.columns, self.n_state = _loop_columns(network, state0), state0.shape[-1]

    def advance(self, alive, count, n_steps):
        """Up to `n_steps` steps (fewer once nobody is alive); returns the steps run too."""
        n = torch.tensor(n_steps, device=alive.device)
        self.columns, alive, count, iterations = self.step_fn(self.columns, alive, count,
                                                              self.weights, n)
        self.calls += 1
        return alive, count, min(int(iterations) * self.steps, n_steps)

    def keep(self, index):
        self.step_fn = self.kernel.compacted()
        self.columns = tuple(c[index] for c in self.columns)
        self.weights = tuple(w[..., index] for w in self.weights)

    def final_state(self):
        return torch.stack(self.columns[:self.n_state], -1)


class _EagerBatch:
    """The current cart-pole batch as (P, n) states and the controller's policy on the
    (P, n_weights) genomes (`ControllerPolicy`, with its memory), advanced by
    `neuroevo.rollouts.eager.advance`, the loop of `balance_steps`, with the network's `baddbmm`."""

    def __init__(self, plant, network, genomes, state0):
        self.plant, self.state, self.calls = plant, state0, 0
        self.policy = ControllerPolicy(network, genomes, lambda y: y.squeeze(-1))

    def advance(self, alive, count, n_steps):
        self.calls += n_steps
        self.state, alive, count = advance(self.plant, self.policy, self.state, alive, count,
                                           n_steps)
        return alive, count, n_steps

    def keep(self, index):
        self.state = self.state[index]
        self.policy.keep(index)

    def final_state(self):
        return self.state


def balance_steps_compiled(
    plant, network, genomes: Tensor, state0: Tensor, max_steps: int, *,
    check_every: int = 50, steps_per_call: int | None = None, shrink: float | None = None,
    compile: bool | None = None, return_state: bool = False, stats: RolloutStats | None = None,
) -> Tensor | tuple[Tensor, Tensor]:
    """Steps each individual of a batched controller's population survives on a cart-pole,
    LongTensor (P,): `neuroevo.rollouts.eager.balance_steps(plant, ControllerPolicy(network,
    genomes, lambda y: y.squeeze(-1)), state0, max_steps)` (for a `BatchedMLP`, the policy
    s -> network(genomes, s).squeeze(-1)), computed with the compiled step (see the module
    docstring).

    Args:
        plant: a cart-pole (`step`, `failed`, `n_state`, `dt`, `integrator`).
        network: a `neuroevo.controllers.Controller` with `plant.n_state` inputs and one
            output; each row's memory starts from its `initial_memory`.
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
    steps_per_call = _steps_per_call(steps_per_call, plant)
    stats = RolloutStats() if stats is None else stats
    genomes, state0, size = genomes.detach(), state0.detach(), len(genomes)
    kernel = None
    if compile_enabled() if compile is None else compile:
        key, kernel = _kernel("cart_pole", plant, network, steps_per_call, genomes, size)
    if kernel is not None:
        # a small batch is not worth the compaction kernel's compile (module docstring)
        compiled_shrink = (SHRINK if size >= COMPACT_FROM else 0.0) if shrink is None else float(shrink)

        def run():
            step_fn, rows = kernel.for_batch(size)
            g, s = _padded(rows, genomes, state0)  # padded with failed copies
            alive = ~plant.failed(s)
            alive[size:] = False
            check = -(-check_every // steps_per_call) * steps_per_call
            batch = _CompiledBatch(kernel, step_fn, steps_per_call, network, g, s)
            return _run(batch, alive, max_steps, check, compiled_shrink, return_state, stats)

        result = _run_compiled(key, kernel, run, stats)
        if result is not _FAILED:
            steps, state = result
            return (steps[:size], state[:size]) if return_state else steps[:size]
    steps, state = _run(_EagerBatch(plant, network, genomes, state0), ~plant.failed(state0),
                        max_steps, check_every, SHRINK if shrink is None else float(shrink),
                        return_state, stats)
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
    MAX_CHECK steps); without compaction (`shrink` 0), one advance of `max_steps`, since the
    compiled loop stops by itself once nobody is alive. Returns the counts and (with
    `return_state`, else None) the states, both in the population's order."""
    small = max_steps < 2**31  # int32 counts are cheaper in the kernel
    count = torch.zeros(alive.shape, dtype=torch.int32 if small else torch.long,
                        device=alive.device)
    counts = states = index = None  # index: where the batch sits in the population
    done, n_alive = 0, int(alive.sum())
    interval = check_every if shrink > 0 else max_steps
    while done < max_steps and n_alive > 0:
        n = min(interval, max_steps - done)
        interval = min(2 * interval, max(check_every, MAX_CHECK))  # most fail early: test often then
        alive, count, ran = batch.advance(alive, count, n)
        done += ran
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

def tracking_error_compiled(
    plant, network, genomes: Tensor, q_desired: Tensor, qd_desired: Tensor, state0: Tensor,
    n_steps: int, *, torque_scale: float | Sequence[float] = 1.0,
    steps_per_call: int | None = None, compile: bool | None = None,
    stats: RolloutStats | None = None,
) -> Tensor:
    """Integrated squared tracking error of each individual of a batched controller's
    population on an arm, (P,): `neuroevo.rollouts.eager.tracking_error(plant, policy, q_desired,
    qd_desired, state0, n_steps)` with the policy e -> network(genomes, e) * torque_scale (its
    `ControllerPolicy` for a controller with memory; one torque per joint;
    squeezed to (P,) for one joint), computed with the compiled step. +inf for an
    individual whose trajectory goes non-finite.

    Args:
        plant: an arm with J joints (state (q, q_dot), 2 J wide; `step`, `dt`, `integrator`).
        network: a `neuroevo.controllers.Controller` with 2 J inputs (the errors e, e_dot)
            and J outputs.
        genomes: (P, network.n_weights), float32 or float64; state0: (P, 2 J), alike.
        q_desired, qd_desired: the path (n_steps, J) at t_k = k plant.dt.
        torque_scale: N m per unit of network output, one number or one per joint.
        steps_per_call, compile, stats: as in `balance_steps_compiled`.
    """
    n_joints = plant.n_state // 2
    _check_population(network, genomes, state0, 2 * n_joints, n_joints, plant.n_state)
    scale = (float(torque_scale),) * n_joints if isinstance(torque_scale, (int, float)) else \
        tuple(float(s) for s in torque_scale)
    if len(scale) != n_joints:
        raise ValueError(f"torque_scale needs 1 or {n_joints} values, got {len(scale)}")
    steps_per_call = _steps_per_call(steps_per_call, plant)
    stats = RolloutStats() if stats is None else stats
    genomes, state0, size = genomes.detach(), state0.detach(), len(genomes)
    kernel = None
    if compile_enabled() if compile is None else compile:
        key, kernel = _kernel("arm", plant, network, steps_per_call, genomes, size, scale)
    if kernel is not None:
        def run():
            return _compiled_tracking(kernel, steps_per_call, network, genomes, state0,
                                   q_desired, qd_desired, n_steps, stats)[:size]

        result = _run_compiled(key, kernel, run, stats)
        if result is not _FAILED:
            return result
    stats.steps = stats.calls = n_steps
    scale_t = torch.tensor(scale, dtype=genomes.dtype, device=genomes.device)

    def torques(y):
        return (y * scale_t).squeeze(-1) if n_joints == 1 else y * scale_t

    return tracking_error(plant, ControllerPolicy(network, genomes, torques), q_desired,
                          qd_desired, state0, n_steps)


def _compiled_tracking(kernel, steps, network, genomes, state0, q_desired, qd_desired, n_steps,
                    stats):
    n_joints = state0.shape[1] // 2
    expected = (n_steps, n_joints)
    if tuple(q_desired.shape) != expected or tuple(qd_desired.shape) != expected:
        raise ValueError(f"q_desired and qd_desired must have shape {expected}, "
                         f"got {tuple(q_desired.shape)} and {tuple(qd_desired.shape)}")
    step_fn, rows = kernel.for_batch(len(genomes))
    genomes, state0 = _padded(rows, genomes, state0)
    rows = -(-n_steps // steps) * steps
    # the path, padded to whole iterations (the padding rows are masked off by n_steps)
    q_path, qd_path = (torch.cat((p.to(state0), p.new_zeros(rows - n_steps, n_joints).to(state0)))
                       for p in (q_desired, qd_desired))
    total = torch.zeros(len(genomes), dtype=state0.dtype, device=state0.device)
    columns, total = step_fn(_loop_columns(network, state0), total,
                             network.kernel_layout(genomes), q_path, qd_path,
                             torch.tensor(n_steps, device=state0.device))
    stats.steps, stats.calls = n_steps, 1
    finite = torch.isfinite(total) & torch.isfinite(torch.stack(columns[:2 * n_joints])).all(0)
    return torch.where(finite, total, torch.full_like(total, math.inf))
