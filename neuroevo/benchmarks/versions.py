"""`neuroevo bench` at two commits in one session: the compiled rates before and after a change.

`python -m neuroevo.benchmarks.versions BEFORE AFTER [--repeats 2] [--bench "--populations 100 10000 --steps 2000"] [--result FILE]`
checks each commit out into a temporary git worktree of this checkout, warms its own compile
cache with one untimed run of the bench, then runs the bench in the two worktrees alternately
(before, after, before, after, ...), so that both meet the same machine and load. The table
gives, for each compiled figure (a cart-pole's rate in M individual-steps/s, the double pole's
generation and an arm's fitness in ms), each commit's best over its runs and after / before
(above 1 is faster after). The bench runs with this interpreter, so both commits must run with
the installed packages.
"""
import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

from neuroevo.docs_tools.results import RESULT_HELP, command_line, measured, result_path, write_result

COLUMNS = ["figure", "before", "after", "after / before"]


def figures(result):
    """A bench result's compiled figures: name -> (value, higher is better)."""
    found = {f"{r['plant']} {r['dtype']} P = {r['population']:,}, M steps/s": (r["steps_per_s"] / 1e6, True)
             for r in result["rows"] if r["method"] == "compiled"}
    if result.get("generation"):
        found["double pole generation, ms"] = (result["generation"]["compiled_s"] * 1e3, False)
    for arm in result.get("arms") or []:
        found[f"{arm['recipe']} fitness, ms"] = (arm["compiled_s"] * 1e3, False)
    return found


def best(runs):
    """Each figure's best over the runs, with its direction."""
    merged = {}
    for run in runs:
        for name, (value, higher) in figures(run).items():
            old = merged.get(name, (value, higher))[0]
            merged[name] = (max(old, value) if higher else min(old, value), higher)
    return merged


def table_rows(before, after):
    rows, after_best = [], best(after)
    for name, (old, higher) in best(before).items():
        new = after_best.get(name, (None, higher))[0]
        ratio = "" if new is None else f"{(new / old if higher else old / new):.2f}"
        rows.append([name, f"{old:.2f}", "" if new is None else f"{new:.2f}", ratio])
    return rows


def bench(tree, cache, out, bench_args):
    """One run of the bench in ``tree`` with its own compile cache; its result's data."""
    subprocess.run([sys.executable, "-m", "neuroevo", "bench", *bench_args, "--result", str(out)], cwd=tree,
                   env={**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(cache)}, check=True, stdout=subprocess.DEVNULL)
    return json.loads(Path(out).read_text())["data"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--bench", default="--populations 100 10000 --steps 2000",
                        help="the bench's arguments (default: %(default)s)")
    parser.add_argument("--result", type=result_path, help=RESULT_HELP)
    args = parser.parse_args(argv)
    bench_args = shlex.split(args.bench)
    with tempfile.TemporaryDirectory(prefix="neuroevo-versions-") as scratch:
        scratch = Path(scratch)
        trees = {}
        try:
            for label, rev in (("before", args.before), ("after", args.after)):
                subprocess.run(["git", "worktree", "add", "--detach", str(scratch / label), rev], check=True,
                               capture_output=True)
                trees[label] = scratch / label
            runs = {"before": [], "after": []}
            for repeat in range(-1, args.repeats):  # repeat -1 fills each commit's cache, untimed
                for label, tree in trees.items():
                    out = scratch / f"{label}-{repeat + 1}.json"
                    data = bench(tree, scratch / f"cache-{label}", out, bench_args)
                    if repeat >= 0:
                        runs[label].append(data)
                    print(f"{label} ({'warm-up' if repeat < 0 else f'run {repeat + 1}'}) done", flush=True)
        finally:
            for tree in trees.values():
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], check=False, capture_output=True)
    rows = table_rows(runs["before"], runs["after"])
    for row in rows:
        print(" | ".join(row))
    if args.result:
        write_result(args.result, measured(
            "neuroevo bench before and after", COLUMNS, rows,
            command=command_line("python -m neuroevo.benchmarks.versions", argv),
            data={"before": args.before, "after": args.after, "bench": bench_args, "runs": runs}))


if __name__ == "__main__":
    main()
