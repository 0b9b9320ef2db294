"""Runs and seed studies spread over processes with ``torch.distributed`` (launched by torchrun).

    torchrun --nproc_per_node=N -m neuroevo run RECIPE.toml ...           one run, sharded
    torchrun --nproc_per_node=N -m neuroevo run RECIPE.toml --seeds 0-9   a study, seeds spread

One run: every rank builds the same population, optimizer and generator from the seed, and
evaluates its contiguous slice of the population (``shard_bounds``); one ``all_gather`` of
``ceil(P / N) + 2`` float64 values a rank (the slice's fitness, padded, a ``fingerprint`` of
the population and an error flag) gives every rank the whole ``(P,)`` fitness, so every rank
takes the identical step and only fitness values cross the network. A `StatefulTask`'s rank
sends its rows' records instead (``record_width`` values a row: a Gymnasium run's mean returns
and observation sums), and every rank concludes the generation from all of them (the fingerprints check
that the steps were identical: a rank whose population differs stops the job). The genetic
operators never see which rank computed which value, and a row's rollout does not depend on
the other rows of its batch, so the run ends exactly as the same seed in one process
(tests/test_distributed.py). Rank 0 alone writes the run folder. A seed study gives rank r
the seeds ``seeds[r::N]``, run on that rank as in one process; rank 0 gathers their summaries
and writes the study's table.

A rank whose work raises still joins the collective with its error flag set, so every rank
learns of it, raises ``RankFailure`` naming the rank and the error, and nothing more is
written (the last checkpoint stays as it was). The same holds for the start of a run (reading
the recipe and the checkpoint: `agreed`, in the command line): a rank that cannot
start stops every rank, where it would leave the others waiting in a collective it never joins.

The backend is gloo for CPU tensors and, where CUDA is available, nccl for CUDA ones
(``"cpu:gloo,cuda:nccl"``): each collective runs on the device its tensor lives on.
"""
import contextlib
import os

import torch
import torch.distributed as dist

from neuroevo.recipe import InputError, RecipeError


class RankFailure(RuntimeError):
    """Raised on every rank when the work of some rank raised; names those ranks."""


def world():
    """``(rank, world size)`` of the default process group, ``(0, 1)`` outside one."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


@contextlib.contextmanager
def launched():
    """Join the process group torchrun describes in the environment (``WORLD_SIZE`` > 1),
    and leave it at the end; outside torchrun, nothing."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        yield
        return
    backend = "gloo"
    if torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        backend = "cpu:gloo,cuda:nccl"
    dist.init_process_group(backend)
    try:
        yield
        # leave together: a rank tearing gloo down while its peer still uses the connection
        # can abort the peer ("terminate called without an active exception")
        dist.barrier()
    finally:
        dist.destroy_process_group()


def shard_bounds(size, ranks, rank):
    """Rows ``[lo, hi)`` of a population of ``size`` that ``rank`` of ``ranks`` evaluates:
    contiguous slices of ``ceil(size / ranks)`` rows, the last ones shorter or empty."""
    chunk = -(-size // ranks)
    return min(rank * chunk, size), min((rank + 1) * chunk, size)


def _describe(error):
    return None if error is None else f"{type(error).__name__}: {error}"


def _raise_failures(errors, what, cause):
    """``RankFailure`` naming every rank whose entry of ``errors`` is not None; on a rank whose
    own error ``cause`` is a bad input, that error (refused as in one process)."""
    failed = [f"rank {rank} of {len(errors)} failed {what}: {error}"
              for rank, error in enumerate(errors) if error is not None]
    if isinstance(cause, InputError):
        raise cause
    if failed:
        raise RankFailure("; ".join(failed)) from cause


def fingerprint(population):
    """An integer digest of the population's bytes, position-weighted (mod 2**52, so that a
    float64 carries it exactly): ranks holding the same population have the same one."""
    data = population.detach().contiguous().view(torch.uint8).flatten().to(torch.int64)
    weights = torch.arange(1, len(data) + 1, device=data.device)
    return float(int((data * weights).sum()) % 2**52)


def sharded_fitness(fitness, population, what="evaluating", width=None):
    """Under torchrun: the ``(P,)`` float64 fitness of ``population``, each rank computing
    ``fitness`` of its slice (``shard_bounds``); one ``all_gather``. With ``width``, ``fitness``
    gives ``(rows, width)`` values a slice (a `StatefulTask`'s records), and so does the result.
    ``RankFailure`` on every rank if any rank's ``fitness`` raised (then one more collective
    carries the messages), or if the ranks' populations differ (their steps were not identical)."""
    if torch.is_grad_enabled() and population.requires_grad:
        raise RecipeError("this optimizer needs the gradient of the fitness, which does not "
                          "cross the processes' all_gather: run it in one process, or a study "
                          "of its seeds (--seeds) under torchrun")
    rank, ranks = world()
    lo, hi = shard_bounds(len(population), ranks, rank)
    chunk, row = -(-len(population) // ranks), width or 1
    mine = torch.zeros(chunk * row + 2, dtype=torch.float64, device=population.device)
    mine[-2] = fingerprint(population)
    error = None
    try:
        if hi > lo:
            mine[:(hi - lo) * row] = fitness(population[lo:hi]).detach().reshape(-1)
    except Exception as raised:  # any failure: the other ranks must hear of it, not hang
        error = raised
        mine[-1] = 1.0
    gathered = [torch.empty_like(mine) for _ in range(ranks)]
    dist.all_gather(gathered, mine)
    table = torch.stack(gathered)  # a row a rank: its slice's values, fingerprint, error flag
    if bool(table[:, -1].any()):
        errors = [None] * ranks
        dist.all_gather_object(errors, _describe(error))
        _raise_failures(errors, what, error)
    if bool((table[:, -2] != table[0, -2]).any()):
        raise RankFailure(f"the ranks' populations differ {what} (fingerprints "
                          f"{table[:, -2].tolist()}): every rank must take the identical step, "
                          "with the same torch build and OMP_NUM_THREADS")
    values = table[:, :-2].reshape(ranks * chunk, row)[:len(population)]
    return values.flatten() if width is None else values


def agreed(work, what="working"):
    """``work()`` on every rank, and its result on this rank once every rank has finished it;
    ``RankFailure`` on every rank if any rank's ``work`` raised (see `_raise_failures`). In one
    process: ``work()``."""
    rank, ranks = world()
    if ranks == 1:
        return work()
    result, error = None, None
    try:
        result = work()
    except Exception as raised:  # any failure: the other ranks must hear of it, not hang
        error = raised
    errors = [None] * ranks
    dist.all_gather_object(errors, _describe(error))
    _raise_failures(errors, what, error)
    return result


def gather_results(work, what="working"):
    """`agreed` ``work()``, and the list of every rank's result, rank by rank, on every rank."""
    result, ranks = agreed(work, what), world()[1]
    results = [result] * ranks
    if ranks > 1:
        dist.all_gather_object(results, result)
    return results
