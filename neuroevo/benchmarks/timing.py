"""How the benchmarks time a call: the best of repeated runs. Its own module, below the
benchmarks that time with it (`rollouts` includes the rows of `gymnasium`, which times with it too)."""
import os
import subprocess
import time

MIN_REPS, MIN_TOTAL_S = 3, 0.5  # each figure: the best of at least 3 runs and 0.5 s


def best_time(run):
    """The shortest of repeated calls of `run` (at least MIN_REPS, MIN_TOTAL_S s in all)."""
    times, begun = [], time.perf_counter()
    while len(times) < MIN_REPS or time.perf_counter() - begun < MIN_TOTAL_S:
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def command_output(argv, cwd=None, **environment):
    """(wall seconds, stdout and stderr together) of the command ``argv`` in a fresh process,
    run in ``cwd``, with ``environment`` added to this process's; ``CalledProcessError``, with
    the output, where it fails."""
    begun = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, check=True, text=True, errors="replace", stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, env={**os.environ, **environment})
    return time.perf_counter() - begun, done.stdout


def command_seconds(argv, **environment):
    """Wall seconds of the command ``argv`` (`command_output`), its output discarded."""
    return command_output(argv, **environment)[0]
