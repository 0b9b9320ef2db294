"""The ``neuroevo`` command line::

    neuroevo run RECIPE.toml [--seed N] [--out DIR] [--set section.key=value ...]
    neuroevo run RECIPE.toml --seeds 0-9 [--out DIR] [--one-at-a-time]   a seed study, its table
    neuroevo run --resume DIR
    neuroevo replay RUN_DIR [--episodes N] [--seed S] [--render-frames]   a gymnasium run's best.pt
    torchrun --nproc_per_node=N -m neuroevo run ...   the same, spread over N processes
"""
import argparse
import json
import sys
import traceback
from pathlib import Path

from neuroevo import distributed
from neuroevo.recipe import RecipeError
from neuroevo.run import Run
from neuroevo.study import format_table, parse_seeds, run_study


def build_parser():
    parser = argparse.ArgumentParser(prog="neuroevo", description="Gradient-free neuroevolution (MGA).")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run a recipe (or resume a run folder)")
    run.add_argument("recipe", nargs="?", help="the recipe TOML file (not needed with --resume)")
    run.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    run.add_argument("--seeds", help="a seed study instead: seeds like 0-9 or 0,2,5-7")
    run.add_argument("--out", help="run folder (default runs/<recipe name>-seed<N>, "
                                   "or runs/<recipe name>-seeds<A>-<B> for a study)")
    run.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override a recipe value, e.g. --set optimizer.pm0=0.7 (repeatable)")
    run.add_argument("--one-at-a-time", action="store_true",
                     help="a study's seeds one after another, not evaluated together in one batch")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    commands.add_parser("bench", add_help=False,
                        help="rollout throughput, the engine against eager torch and Gymnasium "
                             "(options: neuroevo bench --help)")
    replay = commands.add_parser("replay", help="play a gymnasium run's best.pt (neuroevo.replay)")
    replay.add_argument("run_dir", help="the run folder")
    replay.add_argument("--episodes", type=int, help="episodes to play (default: the run's test episodes)")
    replay.add_argument("--seed", type=int, help="reset seed (default: the run's test seed)")
    replay.add_argument("--render-frames", action="store_true", help="save figures/replay_frames.png")
    return parser


def main(argv=None):
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.command == "bench":  # its options are the benchmark module's own
        from neuroevo.benchmarks import rollouts
        rollouts.main(rest)
        return 0
    if args.command == "replay":
        from neuroevo import replay
        return replay.command(args)
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    with distributed.launched():  # under torchrun: the process group, for the whole command
        return _main(args)


def _main(args):
    try:
        if args.seeds and args.recipe and not args.resume:
            seeds = parse_seeds(args.seeds)
            out = args.out or f"runs/{Path(args.recipe).stem}-seeds{seeds[0]}-{seeds[-1]}"
            table = run_study(args.recipe, seeds, out, args.set, progress=not args.quiet,
                              together=not args.one_at_a_time)
            if table is not None:  # under torchrun, rank 0 alone reports
                print(format_table(table, f"{args.recipe}, {len(seeds)} seeds"))
                print(f"study folder: {out}")
            return 0
        if args.resume:
            run = Run.resume(args.resume, args.set)
        elif args.recipe:
            out = args.out or f"runs/{Path(args.recipe).stem}-seed{args.seed}"
            run = Run.start(args.recipe, out, args.seed, args.set)
        else:
            raise RecipeError("neuroevo run needs a RECIPE or --resume DIR")
        summary = run.run(progress=not args.quiet)
    except RecipeError as error:
        print(f"neuroevo: error: {error}", file=sys.stderr)
        return 2
    except distributed.RankFailure as error:
        if error.__cause__ is not None:  # the rank that failed: its traceback
            traceback.print_exception(error.__cause__)
        print(f"neuroevo: error: {error}", file=sys.stderr)
        return 1
    if summary is not None:  # under torchrun, rank 0 alone reports
        print(json.dumps(summary, indent=2))
        print(f"run folder: {run.folder}")
    return 0
