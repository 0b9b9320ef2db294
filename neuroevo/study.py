"""Seed studies: one recipe run for many seeds, and a table of each figure of merit.

``neuroevo run RECIPE --seeds 0-9 --out DIR`` runs seed ``s`` in ``DIR/seed-s`` and writes
``DIR/study.json`` and ``DIR/study.md``: the median, interquartile range and count of every
numeric entry of the runs' ``summary.json`` (nested entries flattened as ``estimate.p1``), and
the success rate where the task has a success test. Running the same command again skips the
seeds already finished and resumes the others from their checkpoints, provided the command's
recipe is theirs up to the budget (``checkpoint.RESUMABLE``): a study can be extended with
more generations (``--set run.generations=N``: the seeds that used up the smaller budget
unsolved go on from their last checkpoint), any other change is refused before any seed runs.

The seeds run together (``run_together``): each generation the populations of every unfinished
run are evaluated in one batch, one rollout of R times the population rather than R rollouts.
What that saves depends on the rollout: the compiled rollout's cost per step barely grows with
the batch, so R populations cost little more than one; an eager cart-pole generation lasts as
long as its longest balancing controller whatever the batch, and the seeds' long rollouts
seldom coincide, so there it saves little. Each run keeps its own generator, optimizer,
folder and checkpoints, and a row's rollout does not depend on the other rows of its batch,
so every run ends exactly as the same seed run alone (tests/test_study.py). Optimizers that must evaluate inside their step (ASAGA judges offspring
against parents; backpropagation needs the gradient) and tasks with a state of their own per
run (``neuroevo.tasks.gymnasium``: the run's seed, observation statistics) run their seeds one
after another.

Under torchrun (``neuroevo.distributed``) rank r runs the seeds ``seeds[r::N]`` of N ranks in
the same way, writing their folders, and rank 0 gathers the summaries and writes the table.

The study folder is checked and locked as a run's is (``neuroevo.run_folder``): it must hold
nothing but a study of the same recipe (its study.json records the recipe), and no other
study runs in it meanwhile; each seed's folder is checked and locked by its run. Seeds
evaluated together are refused before any folder is made when their batch's estimated memory
exceeds the bound (``neuroevo.resolve.check_memory``).
"""
import json
import time
from pathlib import Path

import torch

from neuroevo import distributed
from neuroevo.files import FileRefused, read_text, save
from neuroevo.progress import ProgressBar
from neuroevo.recipe import RecipeError, RunSettings, load_recipe
from neuroevo.report import cell, markdown_table, quartiles, seed_text
from neuroevo.resolve import build_settings, check_memory, resolve
from neuroevo.run import Permissions, Run
from neuroevo.run_folder import MAX_JSON_BYTES, FolderLock, check_new_study
from neuroevo.tasks import StatefulTask

NOT_MERITS = ("seed",)


MAX_SEED = 2**63 - 1  # torch.Generator.manual_seed takes 64 bits; a study folder's name, any
MAX_SEEDS = 10_000  # seeds in one study


def parse_seed(text):
    """One seed: an integer in [0, MAX_SEED]."""
    try:
        seed = int(text)
    except ValueError:
        seed = None
    if seed is None or not 0 <= seed <= MAX_SEED:
        raise RecipeError(f"a seed is an integer in [0, 2**63 - 1], got {text!r}")
    return seed


def parse_seeds(text):
    """``"0-9"``, ``"3"`` or ``"0,2,5-7"`` to a sorted list of distinct seeds, at most
    ``MAX_SEEDS`` (counted before any list is built)."""
    ranges = []
    for part in text.split(","):
        first, dash, last = part.partition("-")
        try:
            lo, hi = parse_seed(first), parse_seed(last if dash else first)
        except RecipeError:
            raise RecipeError(f"--seeds takes seeds like 0-9 or 0,2,5-7, each an integer in "
                              f"[0, 2**63 - 1], got {text!r}") from None
        if lo > hi:
            raise RecipeError(f"--seeds range {part!r} ends before it starts")
        ranges.append((lo, hi))
    if sum(hi - lo + 1 for lo, hi in ranges) > MAX_SEEDS:
        raise RecipeError(f"--seeds {text!r} names more than {MAX_SEEDS} seeds; split the study")
    return sorted(set().union(*(range(lo, hi + 1) for lo, hi in ranges)))


def _flatten(summary, prefix=""):
    for key, value in summary.items():
        if isinstance(value, dict):
            yield from _flatten(value, f"{prefix}{key}.")
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and key not in NOT_MERITS:
            yield prefix + key, float(value)


def merit_table(summaries):
    """``{merit: {median, q25, q75, n}}`` over the runs, plus ``success_rate`` when the task
    has a success test (its summaries have a ``success_generation``, None when unsolved);
    ``success_generation``'s own row covers the solved runs only."""
    values = {}
    for summary in summaries:
        for key, value in _flatten(summary):
            values.setdefault(key, []).append(value)
    table = {}
    for key, column in values.items():
        q25, median, q75 = quartiles(column)
        table[key] = {"median": median, "q25": q25, "q75": q75, "n": len(column)}
    if all("success_generation" in s for s in summaries):
        successes = sum(s["success_generation"] is not None for s in summaries)
        table["success_rate"] = {"median": successes / len(summaries), "q25": None, "q75": None,
                                 "n": len(summaries)}
    return table


MERIT_COLUMNS = ["figure of merit", "median", "q25", "q75", "runs"]


def merit_cells(table):
    """The cells of `merit_table`'s table, a row per figure of merit (`MERIT_COLUMNS`)."""
    return [[key, *(cell(row[part], ".6g") for part in ("median", "q25", "q75")), row["n"]]
            for key, row in table.items()]


def format_table(table, title):
    return f"### {title}\n\n" + markdown_table(MERIT_COLUMNS, merit_cells(table))


def run_together(runs, progress=True):
    """Advance runs of one recipe generation by generation until each is finished, their
    populations evaluated in one batch; each run's wall time gets an equal share of the batch's
    evaluation. Returns their summaries."""
    task = runs[0].setup.task
    if any(run.setup.recipe != runs[0].setup.recipe for run in runs):
        raise RecipeError("runs evaluated together must share one recipe")
    for run in runs:
        run.open(progress=False)
    live = [run for run in runs if not run.finished]
    bar = ProgressBar(max(run.setup.run.generations for run in runs), disable=not progress,
                      desc=f"{len(runs)} seeds")
    try:
        while live:
            begun = time.perf_counter()
            fitness = task.fitness(torch.cat([run.population for run in live]))
            share = (time.perf_counter() - begun) / len(live)
            for run, run_fitness in zip(live, fitness.split([len(run.population) for run in live])):
                run.wall_time += share
                run.advance(run_fitness)
            for run in live:  # a signal: each run stops at this generation (Run.stop_if_asked)
                run.stop_if_asked()
            live = [run for run in live if not run.finished]
            bar.update(running=len(live))
        return [run.close() for run in runs]
    finally:
        bar.close()
        for run in runs:
            run.stop()


def _finished_summary(path):
    try:
        summary = json.loads(read_text(path, MAX_JSON_BYTES))
    except (OSError, FileRefused, UnicodeDecodeError, ValueError, RecursionError):
        summary = None
    if not isinstance(summary, dict):
        raise RecipeError(f"{path} is not a readable summary; delete it to run that seed again")
    return summary


def _ends_within(summary, budget):
    """Whether a seed's finished run is finished under the study's ``budget`` (its
    `RunSettings`) too: it succeeded and stops there, or it ran every generation. A seed that
    used up a smaller budget without success goes on from its last checkpoint."""
    solved = summary.get("success_generation") is not None and budget.stop_on_success
    return solved or not isinstance(summary.get("generations"), int) or summary["generations"] >= budget.generations


def _run_seeds(recipe, seeds, folder, permissions, progress, together):
    """Run (or finish) each of ``seeds`` of the loaded ``recipe`` in this process;
    ``{seed: summary}``. Every seed is checked (the recipe, the checkpoints to resume, the
    memory of the seeds together) before any new seed's folder is made."""
    finished, pending, new = {}, [], {}
    try:
        budget = build_settings(RunSettings, recipe["run"], "run")  # the run table alone: no task built
        for seed in seeds:
            run_folder = folder / f"seed-{seed}"
            summary = _finished_summary(run_folder / "summary.json") if (run_folder / "summary.json").exists() else None
            if summary is not None and _ends_within(summary, budget):
                finished[seed] = summary
            elif (run_folder / "checkpoint.pt").exists():  # the study's recipe, budget aside
                pending.append(Run.resume_as(resolve(recipe, permissions.max_memory), run_folder, shard=False))
            else:
                new[seed] = resolve(recipe, permissions.max_memory)
        if not pending and not new:
            return finished
        first = pending[0].setup if pending else next(iter(new.values()))
        # a stateful task (its own seed and statistics per run: neuroevo.tasks.gymnasium) cannot
        # serve several runs' populations in one batch
        batched = together and first.optimizer_cls.accepts_fitness_values and not isinstance(first.task, StatefulTask)
        if batched:
            check_memory(first, first.population.size * (len(pending) + len(new)), permissions.max_memory)
        pending += [Run.start_as(setup, folder / f"seed-{seed}", seed, False, permissions)
                    for seed, setup in new.items()]
        summaries = run_together(pending, progress) if batched else [run.run(progress=progress) for run in pending]
    finally:  # a failure or a signal: every seed's folder unlocked, its last checkpoint kept
        for run in pending:
            run.stop()
    finished.update((run.seed, summary) for run, summary in zip(pending, summaries))
    return finished


def _claim(folder, recipe, force):
    """The study folder checked (`check_new_study`), made and locked, and checked again under
    the lock; the lock."""
    check_new_study(folder, recipe, force)
    folder.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(folder)
    try:
        check_new_study(folder, recipe, force)
    except BaseException:
        lock.release()
        raise
    return lock


def run_study(recipe_path, seeds, folder, overrides=(), progress=True, together=True,
              permissions=Permissions()):
    """Run (or finish) every seed, then write and return the table (None on ranks other than
    0). ``together``: evaluate the seeds' populations in one batch where the optimizer allows
    it (see the module docstring). ``permissions``: as for `neuroevo.run.Run.start`."""
    folder, (rank, ranks) = Path(folder), distributed.world()
    begun = time.perf_counter()
    recipe = load_recipe(recipe_path, overrides)
    resolved = resolve(recipe, permissions.max_memory).recipe
    lock = distributed.agreed(lambda: _claim(folder, resolved, permissions.force) if rank == 0 else None,
                              "starting the study")
    try:
        parts = distributed.gather_results(lambda: _run_seeds(
            recipe, seeds[rank::ranks], folder, permissions, progress and rank == 0, together),
            "in the seed study")
        if rank != 0:
            return None
        finished = {seed: summary for part in parts for seed, summary in part.items()}
        summaries = [finished[seed] for seed in seeds]
        table = merit_table(summaries)
        save(json.dumps({"seeds": seeds, "together": together, "processes": ranks,
                         "wall_time_s": round(time.perf_counter() - begun, 3), "recipe": resolved,
                         "table": table, "runs": summaries}, indent=2) + "\n", folder / "study.json")
        title = f"{Path(recipe_path).name}, seeds {seed_text(seeds)} ({len(seeds)} runs)"
        save(format_table(table, title), folder / "study.md")
        return table
    finally:
        if lock is not None:
            lock.release()
