"""A threaded compiled rollout on the threads it is given, with a busy process beside it and without.

`python -m neuroevo.benchmarks.threads [--population 10000] [--steps 4000] [--reps 3] [--result FILE]`
compiles the single pole's rollout (float32, the paper's network, nobody failing) once and times
it alternately on one thread, on every core of the process, and on the count that
`neuroevo.rollouts.engine.free_cores` reads when the rollout starts (what a run uses): first
with the machine as it is, then beside a busy process that the benchmark starts
(`python -c "while True: pass"`) and stops. A thread whose core another process holds makes each
loop iteration's join wait for the scheduler, so the chosen count should do as well as the
better of the other two in both cases. All give the same bits (asserted).
"""
import argparse
import os
import subprocess
import sys
import time

import torch

from neuroevo.benchmarks.rollouts import NO_FAIL, population
from neuroevo.docs_tools.results import RESULT_HELP, command_line, measured, result_path, write_result
from neuroevo.rollouts import engine
from neuroevo.rollouts.engine import balance_steps_compiled
from plants import SinglePole

BUSY = [sys.executable, "-c", "while True: pass"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--population", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--result", type=result_path, help=RESULT_HELP)
    args = parser.parse_args(argv)
    plant = SinglePole(**NO_FAIL)
    network, genomes, state0 = population(plant, args.population)
    cores, chosen = len(os.sched_getaffinity(0)), engine.free_cores
    balance_steps_compiled(plant, network, genomes, state0, 50)  # compiles
    ways = {"1 thread": lambda: 1, f"{cores} threads": lambda: cores, "chosen": chosen}
    rows, first = [], None
    for beside in ("nothing started", "a busy process"):
        busy = subprocess.Popen(BUSY) if beside == "a busy process" else None
        try:
            time.sleep(0.5 if busy else 0.0)
            for rep in range(-1, args.reps):  # rep -1 warms each way up, untimed
                for way, count in ways.items():
                    threads = count()
                    engine.free_cores = lambda threads=threads: threads
                    begun = time.perf_counter()
                    steps = balance_steps_compiled(plant, network, genomes, state0, args.steps, shrink=0.0)
                    rate = args.population * args.steps / (time.perf_counter() - begun) / 1e6
                    first = steps if first is None else first
                    assert torch.equal(steps, first), "the thread count changed the result"
                    if rep < 0:
                        continue
                    rows.append({"beside": beside, "rep": rep, "way": way, "threads": threads,
                                 "M_steps_per_s": round(rate, 2), "load_average": os.getloadavg()[0]})
                    print(f"beside {beside}, rep {rep}: {way} ({threads}): {rate:.1f} M individual-steps/s, "
                          f"load average {rows[-1]['load_average']:.2f}", flush=True)
        finally:
            engine.free_cores = chosen
            if busy:
                busy.kill()
                busy.wait()
    if args.result:
        write_result(args.result, measured(
            "A threaded kernel beside a busy process and without",
            ["beside", "repeat", "threads", "count", "M individual-steps/s", "load average"],
            [[r["beside"], r["rep"], r["way"], r["threads"], f"{r['M_steps_per_s']:.1f}", f"{r['load_average']:.2f}"]
             for r in rows],
            command=command_line("python -m neuroevo.benchmarks.threads", argv), data=rows))


if __name__ == "__main__":
    main()
