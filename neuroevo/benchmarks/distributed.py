"""One process against two: seconds per generation of a run sharded with torch.distributed,
and what its one collective a generation costs on its own.

    python -m neuroevo.benchmarks.distributed [--recipe recipes/arm2_mga.toml]
        [--populations 100,1000,4000] [--generations 3] [--repeats 2] [--out DIR] [--result FILE]
    python -m neuroevo.benchmarks.distributed --recipe recipes/mujoco_halfcheetah_ars.toml \
        --populations 64 --generations 2       (the mujoco extra: ARS's own population)

For each population size P the recipe runs four ways, each a fresh ``neuroevo run`` with
eager rollouts (``NEUROEVO_COMPILE=0``: a compile would be paid again in every process and
at every size): one process on 1 thread, one process on 2 threads, ``torchrun
--nproc_per_node=2`` with 1 thread a process, and two independent one-process runs at once.
The last gives the machine's own limit for two processes: two copies of the one-process job
get ``2 t1 / t2`` times the work of one done (``t2`` the copies' mean time a generation),
which is 2 only where two processes share nothing (cores, caches, memory bandwidth, other
jobs); the torchrun speed-up ``t1 / t_torchrun`` is then stated as a fraction of that limit. A
generation's time is the summary's ``wall_time_s`` (time spent in generations: start-up,
imports and figures excluded) over its generations, the least of ``--repeats`` launches (the
machine may be busy with other work).
Then, under torchrun, ``sharded_fitness`` of a fitness that costs nothing is timed: the price
of the generation's ``all_gather`` (gloo on localhost; the ``fingerprint`` of the population
included), in which each rank sends ``8 (ceil(P / N) w + 2)`` bytes: ``w`` = 1, a row's
fitness, or a `StatefulTask`'s ``record_width`` (a Gymnasium task's mean return and
observation moments).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from neuroevo import distributed
from neuroevo.docs_tools.results import RESULT_HELP, command_line, measured, result_path, write_result
from neuroevo.recipe import load_recipe
from neuroevo.report import markdown_table
from neuroevo.resolve import resolve
from neuroevo.tasks import StatefulTask

TORCHRUN = ["-m", "torch.distributed.run", "--nproc_per_node=2", "--rdzv-backend=c10d",
            "--rdzv-endpoint=localhost:0"]
WAYS = {"1 process, 1 thread": ([], 1), "1 process, 2 threads": ([], 2),
        "2 processes, 1 thread each": (TORCHRUN, 1)}


def _command(launcher, threads, *args):
    return ([sys.executable, *launcher, "-m", *map(str, args)],
            {**os.environ, "OMP_NUM_THREADS": str(threads), "NEUROEVO_COMPILE": "0"})


def _launch(launcher, threads, *args):
    command, env = _command(launcher, threads, *args)
    return subprocess.run(command, env=env, check=True, capture_output=True, text=True).stdout


def _run_args(recipe, size, generations, folder):
    return ("neuroevo", "run", recipe, "--out", folder, "--quiet", "--set", f"population.size={size}",
            "--set", f"run.generations={generations}", "--set", "run.stop_on_success=false")


def _seconds(folder):
    summary = json.loads((Path(folder) / "summary.json").read_text())
    return summary["wall_time_s"] / summary["generations"]


def seconds_per_generation(recipe, size, generations, folder, launcher, threads):
    _launch(launcher, threads, *_run_args(recipe, size, generations, folder))
    return _seconds(folder)


def copies_at_once(recipe, size, generations, folder, copies=2):
    """The mean seconds a generation of ``copies`` one-process, one-thread runs started together."""
    folders = [Path(folder) / f"copy-{i}" for i in range(copies)]
    launched = [subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                for command, env in (_command([], 1, *_run_args(recipe, size, generations, f)) for f in folders)]
    for process in launched:
        if process.wait() != 0:
            raise subprocess.CalledProcessError(process.returncode, process.args, stderr=process.stderr.read())
    return sum(map(_seconds, folders)) / copies


def row_width(recipe):
    """The values a row sends: its fitness, or a `StatefulTask`'s ``record_width`` records."""
    task = resolve(load_recipe(recipe)).task
    return task.record_width if isinstance(task, StatefulTask) else 1


def time_gather(sizes, width, calls=200):
    """Under torchrun: microseconds per ``sharded_fitness`` call of a free fitness of ``width``
    values a row, by P."""
    timings = {}
    for size in sizes:
        population = torch.zeros(size, width)
        for _ in range(10):
            distributed.sharded_fitness(lambda rows: rows, population, width=width)
        begun = time.perf_counter()
        for _ in range(calls):
            distributed.sharded_fitness(lambda rows: rows, population, width=width)
        timings[size] = (time.perf_counter() - begun) / calls * 1e6
    return timings


COLUMNS = ["P", *WAYS, "2 copies at once (each)", "2 processes against 1 thread",
           "limit: 2 copies against 1", "against the limit", "all_gather (us)", "bytes sent a rank"]


def measure(recipe, sizes, generations, repeats, out):
    """The rows of the table (`COLUMNS`) and the load average before and after."""
    before, width = os.getloadavg()[0], row_width(recipe)
    gather = json.loads(_launch(TORCHRUN, 1, "neuroevo.benchmarks.distributed", "--gather-only",
                                "--width", str(width), "--populations", ",".join(map(str, sizes))).splitlines()[-1])
    rows = []
    for size in sizes:
        seconds = [min(seconds_per_generation(recipe, size, generations,
                                              Path(out) / f"P{size}-{i}-{r}", *way)
                       for r in range(repeats))
                   for i, way in enumerate(WAYS.values())]
        together = min(copies_at_once(recipe, size, generations, Path(out) / f"P{size}-copies-{r}")
                       for r in range(repeats))
        speedup, limit = seconds[0] / seconds[2], 2 * seconds[0] / together
        rows.append([size, *(f"{s:.3g}" for s in seconds), f"{together:.3g}", f"{speedup:.2f}x",
                     f"{limit:.2f}x", f"{speedup / limit:.2f}", f"{gather[str(size)]:.0f}",
                     8 * (-(-size // 2) * width + 2)])
    return rows, [f"{os.cpu_count()} cores; 1-minute load average {before:.1f} before, "
                  f"{os.getloadavg()[0]:.1f} after"]


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m neuroevo.benchmarks.distributed",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--recipe", default="recipes/arm2_mga.toml")
    parser.add_argument("--populations", default="100,1000,4000",
                        help="population sizes, comma-separated")
    parser.add_argument("--generations", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2,
                        help="launches of each way; the least time counts")
    parser.add_argument("--out", help="folder for the runs (default: a temporary one)")
    parser.add_argument("--result", type=result_path, help=RESULT_HELP)
    parser.add_argument("--gather-only", action="store_true",  # the workers of torchrun
                        help=argparse.SUPPRESS)
    parser.add_argument("--width", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    sizes = [int(size) for size in args.populations.split(",")]
    if args.gather_only:
        with distributed.launched():
            timings = time_gather(sizes, args.width)
            if distributed.world()[0] == 0:
                print(json.dumps(timings))
        return 0
    with tempfile.TemporaryDirectory() as scratch:
        rows, details = measure(args.recipe, sizes, args.generations, args.repeats, args.out or scratch)
    print(f"{Path(args.recipe).name}, {args.generations} generations, seconds per generation "
          f"(least of {args.repeats} launches)\n\n" + markdown_table(COLUMNS, rows) + "\n".join(details))
    if args.result:
        write_result(args.result, measured(
            "One process against two: seconds per generation under torchrun", COLUMNS, rows,
            details=details, recipe=[args.recipe],
            command=command_line("python -m neuroevo.benchmarks.distributed", argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
