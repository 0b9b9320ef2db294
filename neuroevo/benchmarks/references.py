"""Where MGA stands: the references table (README, "Where MGA stands").

    python -m neuroevo.benchmarks.references [--seeds 0-19] [--out runs/references] [--tiny]
    python -m neuroevo.benchmarks.references --tune [--out runs/references]

For each task (the paper's single and double pole, the literature's standard double pole,
Markov and non-Markov) and each optimizer (MGA as the task's recipe has it, the paper's SGA,
random search, CMA-ES; MGA tuned on the standard Markov task), a seed study
(`neuroevo.study.run_study`) of the task's recipe with the
optimizer's ``[optimizer]`` table swapped in and the row's budget of generations. A row
gives the evaluations to solve (controller rollouts up to and including the first
generation whose success test passes: median and quartiles over the solved runs), the
success rate within the budget, and the generalization score (`neuroevo.tasks.generalization`) of
each run's solution (the solving champion, or the best controller of an unsolved run). The
run time is the runs' time in generations, summed (on a shared machine it includes the time
other jobs held the processor).
Beside them, the published figures for the standard Markov task. Writes ``OUT/table.md``,
``OUT/table.json``, the variant recipes under ``OUT/recipes`` and the studies under
``OUT/<row>``; run again, it reuses the finished runs. ``--tiny`` is the smoke test's budget.

The seeds run one after another, not evaluated together in one batch: the fused engine
compiles a kernel for each new batch size, and a batch of seeds shrinks as they solve, while
one population of 100 keeps one size. (On the shared 2-core machine the first 100-generation
run of the standard double pole took 183 s, its compile included; the next four 4 to 10 s.)
"""
import argparse
import json
import statistics
import sys
from pathlib import Path

import torch

from neuroevo.tasks.generalization import generalization_score
from neuroevo.recipe import RECIPES, dump_recipe, load_recipe
from neuroevo.run import resolve
from neuroevo.study import parse_seeds, run_study

REPORT_SEEDS = tuple(range(20))
TUNING_SEEDS = tuple(range(100, 105))  # recipes/double_pole_tuned.toml was tuned on these
# the paper's recommended ranges (section 3), within which the tuned recipe was chosen
RECOMMENDED = {"pm0": (0.5, 1.0), "pm_low": (0.0, 0.1), "k": (1.0, 10.0), "k1": (0.8, 1.0),
               "n_reset": (1, 100)}

# --tune: MGA settings tried on TUNING_SEEDS on the standard Markov task (each a set of
# overrides of recipes/double_pole_standard.toml), chosen before any was run: the paper's
# open settings (mutation scale, population size) and eq. (1)-(2)'s inside their ranges
TUNING_CANDIDATES = {
    "paper": [],
    "scale 0.3": ["optimizer.mutation_scale=0.3"],
    "scale 0.3, pm_low 0.1": ["optimizer.mutation_scale=0.3", "optimizer.pm_low=0.1"],
    "pm0 1.0, n_reset 10": ["optimizer.pm0=1.0", "optimizer.n_reset=10"],
}
TUNING_GENERATIONS = 100

TASKS = {  # task: (recipe, generations of the full budget, of 100 controllers each)
    "single pole (paper)": ("single_pole.toml", 100),
    "double pole (paper)": ("double_pole.toml", 150),
    "standard double pole, Markov": ("double_pole_standard.toml", 150),
    "standard double pole, non-Markov": ("double_pole_standard_nonmarkov.toml", 100),
}
OPTIMIZERS = {  # optimizer: the recipe whose [optimizer] table it is (None: the task's own)
    "MGA": None,
    "SGA": "double_pole_sga.toml",
    "random search": "double_pole_random_search.toml",
    "CMA-ES": "double_pole_cmaes.toml",
}
TUNED = ("standard double pole, Markov", "MGA tuned", "double_pole_tuned.toml")
PUBLISHED = [  # Stanley and Miikkulainen (2002), Evolutionary Computation 10(2), Table 1
    ("SANE", "12,600"), ("ESP", "3,800"), ("NEAT", "3,600"),
]
TINY = ["population.size=8", "run.generations=2", "task.max_steps=200", "task.figure_steps=10"]


def seed_text(seeds):
    """``0-19`` for a run of consecutive seeds, else a comma list."""
    seeds = sorted(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def variant(task_recipe, optimizer_recipe, generations, path):
    """The task's recipe with another recipe's [optimizer] table and the row's budget,
    written to ``path``. CMA-ES's sigma0 is scaled to the task's initial weight range (the
    shipped value is for [-1, 1])."""
    recipe = load_recipe(RECIPES / task_recipe)
    if optimizer_recipe is not None:
        recipe["optimizer"] = load_recipe(RECIPES / optimizer_recipe)["optimizer"]
    if recipe["optimizer"]["name"] == "pycma":
        lo, hi = recipe["population"]["init_range"]
        recipe["optimizer"]["sigma0"] = recipe["optimizer"]["sigma0"] * (hi - lo) / 2
    recipe["run"]["generations"] = generations
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_recipe(recipe))
    return path


def solution(run_folder):
    """The controller a run found: its solving champion (the last generation's fittest
    string) when solved, else its best controller (best.pt)."""
    summary = json.loads((run_folder / "summary.json").read_text())
    if summary.get("success_generation") is not None:
        best = torch.load(run_folder / "checkpoint.pt", weights_only=True)["optimizer"]["state"]["best_string"]
        return torch.cat([piece.flatten() for piece in best])
    return torch.load(run_folder / "best.pt", weights_only=True)["genome"]


def quartiles(values):
    if not values:
        return None
    if len(values) == 1:
        return [values[0]] * 3
    q25, q50, q75 = statistics.quantiles(values, n=4, method="inclusive")
    return [q25, statistics.median(values), q75]


def study_row(task_name, optimizer_name, recipe, seeds, folder, overrides):
    run_study(recipe, seeds, folder, overrides, progress=False, together=False)
    study = json.loads((folder / "study.json").read_text())
    setup = resolve(load_recipe(recipe, overrides))
    runs = study["runs"]
    solved = [r for r in runs if r.get("success_generation") is not None]
    return {
        "task": task_name, "optimizer": optimizer_name, "recipe": str(recipe), "seeds": list(seeds),
        "runs": len(runs), "budget_generations": setup.run.generations,
        "budget_evaluations": setup.run.generations * setup.population.size,
        "success_rate": len(solved) / len(runs),
        "evaluations": quartiles(sorted(r["evaluations"] for r in solved)),
        "generalization": [generalization_score(setup.task, solution(folder / f"seed-{r['seed']}"))
                           for r in runs],
        "wall_time_s": sum(r["wall_time_s"] for r in runs),
    }


def rows_to_run():
    for task_name, (task_recipe, generations) in TASKS.items():
        for optimizer_name, optimizer_recipe in OPTIMIZERS.items():
            yield task_name, optimizer_name, task_recipe, optimizer_recipe, generations
    task_name, optimizer_name, tuned = TUNED
    if task_name in TASKS:
        yield task_name, optimizer_name, tuned, None, TASKS[task_name][1]


def number(x):
    return "" if x is None else f"{x:,.0f}"


def format_table(rows):
    lines = ["| task | optimizer | budget (evaluations) | seeds | success rate | evaluations to solve, "
             "median [q25, q75] | generalization of 625, median [q25, q75] | run time (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        ev = r["evaluations"]
        solved = f"{number(ev[1])} [{number(ev[0])}, {number(ev[2])}]" if ev else "none solved"
        gen = quartiles(sorted(r["generalization"]))
        lines.append(f"| {r['task']} | {r['optimizer']} | {number(r['budget_evaluations'])} | "
                     f"{seed_text(r['seeds'])} | {round(r['success_rate'] * r['runs'])}/{r['runs']} | {solved} | "
                     f"{number(gen[1])} [{number(gen[0])}, {number(gen[2])}] | {r['wall_time_s']:,.0f} |")
    for method, evaluations in PUBLISHED:
        lines.append(f"| standard double pole, Markov | {method} (published) | | | | {evaluations} | | |")
    lines += ["", "Published: K. O. Stanley and R. Miikkulainen, \"Evolving neural networks through "
              "augmenting topologies\", Evolutionary Computation 10(2), 99-127, 2002, Table 1 "
              "(double pole with velocities; their networks and evaluation counts, not rerun here)."]
    return "\n".join(lines) + "\n"


def tune(out, tiny):
    """Each tuning candidate over TUNING_SEEDS; returns and writes ``OUT/tuning.json``: per
    candidate the success rate, the quartiles of the evaluations (an unsolved run counts its
    whole budget) and of the best balance reached. The ranking: the highest median best
    balance (100,000 when solved), then the lowest median evaluations."""
    results = {}
    for name, overrides in TUNING_CANDIDATES.items():
        folder = out / "tuning" / name.replace(" ", "_").replace(",", "")
        overrides = [f"run.generations={TUNING_GENERATIONS}", *overrides, *(TINY if tiny else [])]
        run_study(RECIPES / "double_pole_standard.toml", list(TUNING_SEEDS), folder, overrides,
                  progress=False, together=False)
        runs = json.loads((folder / "study.json").read_text())["runs"]
        results[name] = {"overrides": overrides, "success_rate": sum(r["success_generation"] is not None
                                                                     for r in runs) / len(runs),
                         "evaluations": quartiles(sorted(r["evaluations"] for r in runs)),
                         "best_balance": quartiles(sorted(r["best_fitness"] for r in runs))}
        print(name, results[name], flush=True)
    (out / "tuning.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m neuroevo.benchmarks.references",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default=seed_text(REPORT_SEEDS), help="seeds, like 0-19")
    parser.add_argument("--out", default="runs/references", help="output folder")
    parser.add_argument("--tiny", action="store_true", help="a smoke-test budget (2 generations of 8)")
    parser.add_argument("--tune", action="store_true",
                        help="instead, run the tuning candidates on the tuning seeds (TUNING_SEEDS)")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    seeds, out = parse_seeds(args.seeds), Path(args.out)
    if args.tune:
        tune(out, args.tiny)
        return 0
    if set(seeds) & set(TUNING_SEEDS):
        print(f"warning: seeds {sorted(set(seeds) & set(TUNING_SEEDS))} were the tuned recipe's "
              "tuning seeds", file=sys.stderr)
    rows = []
    for task_name, optimizer_name, task_recipe, optimizer_recipe, generations in rows_to_run():
        name = f"{Path(task_recipe).stem}-{optimizer_name.replace(' ', '_')}"
        recipe = variant(task_recipe, optimizer_recipe, generations, out / "recipes" / f"{name}.toml")
        rows.append(study_row(task_name, optimizer_name, recipe, seeds, out / name, TINY if args.tiny else []))
        print(format_table(rows[-1:]).splitlines()[2], flush=True)
    (out / "table.json").write_text(json.dumps({"rows": rows, "published": PUBLISHED}, indent=2) + "\n")
    (out / "table.md").write_text(format_table(rows))
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
