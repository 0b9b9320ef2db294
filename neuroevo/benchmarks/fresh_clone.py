"""The README's test command on a fresh clone, timed: `make setup`, then `make test`.

    python -m neuroevo.benchmarks.fresh_clone [--result FILE]

Clones the checkout's committed HEAD into a temporary folder and runs there, one after the other,
``make setup`` (a new virtual environment; pip with an empty cache folder of its own, so every
package is downloaded, as on a new machine) and ``make test`` (pytest on every core, with an
empty compile cache: a new ``TORCHINDUCTOR_CACHE_DIR``), each timed whole; the table gives their
wall times, their sum, and pytest's last line. What the machine's own caches hold (the files the
system has read lately) is not emptied, so a first run on a new machine can be slower. Run it
from the top folder of a checkout; it takes as long as the two commands.
"""
import argparse
import re
import subprocess
import tempfile
from pathlib import Path

from neuroevo.benchmarks.timing import command_output
from neuroevo.docs_tools.results import RESULT_HELP, command_line, docstring_prose, measured, result_path, write_result
from neuroevo.report import markdown_table

COLUMNS = ["command", "wall time (s)", "outcome"]
PYTEST_SUMMARY = re.compile(r"^=*\s*(\d+ (passed|failed|error).*) in [\d.]+s")


def clone_head(folder):
    """A clone of this checkout's committed HEAD in ``folder``/clone: (its path, its commit)."""
    clone = Path(folder) / "clone"
    subprocess.run(["git", "clone", "--quiet", ".", str(clone)], check=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=clone, check=True, capture_output=True, text=True)
    return clone, commit.stdout.strip()


def pytest_outcome(output):
    """pytest's summary (``1039 passed, 5 skipped, ...``) from its output, without its time."""
    lines = [m.group(1) for m in map(PYTEST_SUMMARY.match, output.splitlines()) if m]
    if not lines:
        raise ValueError("no pytest summary line in the output of make test")
    return lines[-1]


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m neuroevo.benchmarks.fresh_clone", description=__doc__.splitlines()[0])
    parser.add_argument("--result", type=result_path, help=RESULT_HELP)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        clone, commit = clone_head(scratch)
        setup, _ = command_output(["make", "setup"], clone, PIP_CACHE_DIR=str(scratch / "pip-cache"))
        test, output = command_output(["make", "test"], clone, TORCHINDUCTOR_CACHE_DIR=str(scratch / "compile-cache"))
    rows = [["`make setup`", f"{setup:.1f}", "a new virtual environment, every package downloaded"],
            ["`make test`", f"{test:.1f}", pytest_outcome(output)],
            ["both", f"{setup + test:.1f}", ""]]
    print(markdown_table(COLUMNS, rows), end="")
    if args.result:
        result = measured("The README's test command on a fresh clone", COLUMNS, rows, intro=docstring_prose(__doc__),
                          command=command_line("python -m neuroevo.benchmarks.fresh_clone", argv))
        write_result(args.result, {**result, "code_version": commit})  # what was tested: the clone's
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
