"""One run of a recipe: the generation loop, TensorBoard, checkpoints, resume, run-folder outputs.

The run folder holds::

    recipe.toml      the resolved recipe (every default written out), what --resume reads
    checkpoint.pt    population, optimizer state, history, best string (written atomically)
    best.pt          the best controller: genome, fitness, generation, recipe (and, for a
                     stateful task, its merit and policy_state: neuroevo/tasks/__init__.py)
    summary.json     the final figures of merit
    figures/*.png    the experiment's figures (also sent to TensorBoard)
    tensorboard/     scalars each generation and fitness histograms

Everything random comes from one ``torch.Generator`` seeded with the run's seed, and every
task's fitness is a deterministic function of the population, so a resumed run ends in
exactly the state of an uninterrupted one.
"""
import dataclasses
import inspect
import json
import os
import time
from pathlib import Path

import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from neuroevo import distributed
from neuroevo.analysis.plots import fitness_curve
from neuroevo.genomes import binary_population, population_diversity, real_population
from neuroevo.optim import OPTIMIZERS
from neuroevo.recipe import (PopulationSettings, RecipeError, RunSettings, build_settings,
                             check_optimizer_keys, dump_recipe, load_recipe)
from neuroevo.tasks import TASKS


@dataclasses.dataclass
class Setup:
    """A recipe turned into objects, checked before any work."""

    recipe: dict  # resolved: every default written out
    task: object
    population: PopulationSettings
    run: RunSettings
    optimizer_cls: type
    optimizer_kwargs: dict


def _named(registry, table, section):
    name = table.get("name")
    if name not in registry:
        raise RecipeError(f"{section}.name must be one of {sorted(registry)}, got {name!r}")
    return registry[name]


def resolve(recipe):
    """Check a loaded recipe and build its task and settings; ``RecipeError`` names a bad key."""
    task_cls = _named(TASKS, recipe["task"], "task")
    task = build_settings(task_cls, {k: v for k, v in recipe["task"].items() if k != "name"}, "task")
    population = build_settings(PopulationSettings, recipe["population"], "population")
    run = build_settings(RunSettings, recipe["run"], "run")
    optimizer_cls = _named(OPTIMIZERS, recipe["optimizer"], "optimizer")
    kwargs = {k: v for k, v in recipe["optimizer"].items() if k != "name"}
    check_optimizer_keys(optimizer_cls, kwargs)
    defaults = {name: p.default for name, p in inspect.signature(optimizer_cls).parameters.items()
                if p.kind is p.KEYWORD_ONLY and name != "generator"}
    kwargs = {**defaults, **kwargs}
    if "init_range" in defaults and kwargs["init_range"] is None:  # random search, CMA-ES
        kwargs["init_range"] = population.init_range  # start from the initial distribution
    if task.genome == "binary" and population.init_range is not None:
        raise RecipeError("population.init_range applies to real genomes; this task's are binary")
    if task.genome == "real" and population.init_range is None and kwargs.get("bounds") is None:
        raise RecipeError("real genomes need population.init_range or optimizer.bounds")
    resolved = {
        "task": {"name": recipe["task"]["name"], **dataclasses.asdict(task)},
        "population": dataclasses.asdict(population),
        "run": dataclasses.asdict(run),
        "optimizer": {"name": recipe["optimizer"]["name"],
                      **{k: list(v) if isinstance(v, tuple) else v for k, v in kwargs.items() if v is not None}},
    }
    resolved["population"] = {k: v for k, v in resolved["population"].items() if v is not None}
    setup = Setup(resolved, task, population, run, optimizer_cls, kwargs)
    try:  # building the optimizer on a throwaway population checks every hyperparameter
        make_optimizer(setup, initial_population(setup, torch.Generator().manual_seed(0)))
    except ValueError as error:
        raise RecipeError(f"[optimizer]: {error}") from None
    return setup


def initial_population(setup, generator):
    size, task = setup.population.size, setup.task
    if task.genome == "binary":
        return binary_population(size, task.n_genes, generator=generator)
    bounds = setup.population.init_range or setup.optimizer_kwargs["bounds"]
    return real_population(size, task.n_genes, bounds, generator=generator, dtype=task.torch_dtype)


def make_optimizer(setup, population, generator=None):
    try:
        return setup.optimizer_cls(population, generator=generator, **setup.optimizer_kwargs)
    except (ValueError, TypeError) as error:
        raise RecipeError(f"[optimizer]: {error}") from None


def _save_atomically(obj, path):
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Run:
    """A recipe's run in a folder: ``Run.start(...)`` or ``Run.resume(folder)``, then ``.run()``.

    ``shard``: under torchrun, evaluate the population across the ranks, rank 0 alone writing
    the folder (``neuroevo.distributed``); False runs it whole in this process (a study's seed).
    """

    def __init__(self, setup, folder, seed, checkpoint=None, shard=True):
        self.setup, self.folder, self.seed = setup, Path(folder), seed
        rank, ranks = distributed.world()
        self.shard = shard and ranks > 1
        self.writes = not self.shard or rank == 0
        self.generator = torch.Generator().manual_seed(seed)
        self.population = initial_population(setup, self.generator)
        self.optimizer = make_optimizer(setup, self.population, self.generator)
        self.history, self.evaluations, self.best, self.success_generation = [], 0, None, None
        self.wall_time = 0.0  # seconds spent in generations, over every resumed part
        if checkpoint is not None:
            self.population.copy_(checkpoint["population"])
            self.optimizer.load_state_dict(checkpoint["optimizer"])
            self.history, self.evaluations = checkpoint["history"], checkpoint["evaluations"]
            self.best, self.success_generation = checkpoint["best"], checkpoint["success_generation"]
            self.wall_time = checkpoint["wall_time"]
        if hasattr(setup.task, "start"):  # a stateful task (neuroevo.tasks.gymnasium): its seed, its state
            setup.task.start(seed, None if checkpoint is None else checkpoint["task"])

    @classmethod
    def start(cls, recipe_path, folder, seed=0, overrides=(), shard=True):
        folder = Path(folder)
        if (folder / "checkpoint.pt").exists():
            raise RecipeError(f"{folder} already holds a run: pass --resume {folder}, or another --out")
        run = cls(resolve(load_recipe(recipe_path, overrides)), folder, seed, shard=shard)
        if run.writes:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "recipe.toml").write_text(dump_recipe(run.setup.recipe))
        return run

    @classmethod
    def resume(cls, folder, overrides=(), shard=True):
        folder = Path(folder)
        if not (folder / "checkpoint.pt").exists():
            raise RecipeError(f"nothing to resume: no checkpoint.pt in {folder}")
        setup = resolve(load_recipe(folder / "recipe.toml", overrides))
        checkpoint = torch.load(folder / "checkpoint.pt", weights_only=True)
        return cls(setup, folder, checkpoint["seed"], checkpoint, shard)

    def evaluate(self, fitness=None):
        """The population's fitness: the task's, or ``fitness`` computed for it elsewhere (a
        batch of several runs, or another process); counted either way."""
        if fitness is None and self.shard:
            fitness = distributed.sharded_fitness(self.setup.task.fitness, self.population,
                                                  f"in generation {len(self.history)}")
        elif fitness is None:
            fitness = self.setup.task.fitness(self.population)
        self.evaluations += len(fitness)
        self.last_fitness = fitness
        return fitness

    @property
    def finished(self):
        return len(self.history) >= self.setup.run.generations or (
            self.success_generation is not None and self.setup.run.stop_on_success)

    def open(self, progress=True):
        """Start logging (TensorBoard from this generation on, the progress bar)."""
        start, total = len(self.history), self.setup.run.generations
        self.writer = None  # under torchrun only rank 0 writes (see __init__)
        if self.writes:
            self.writer = SummaryWriter(self.folder / "tensorboard", purge_step=start)
        self.bar = tqdm(total=total, initial=start, disable=not (progress and self.writes),
                        desc=self.folder.name)

    def advance(self, fitness=None):
        """One generation (``fitness``: this population's, computed elsewhere), logged, and a
        checkpoint when one is due."""
        begun, generation = time.perf_counter(), len(self.history)
        self.step(generation, self.writer, fitness)
        self.wall_time += time.perf_counter() - begun
        self.bar.update()
        self.bar.set_postfix(best=f"{self.history[-1]['best']:.4g}", pm=f"{self.history[-1]['pm']:.3f}")
        if (generation + 1) % self.setup.run.checkpoint_every == 0:
            self.checkpoint()

    def close(self):
        """The last checkpoint and the run folder's outputs; returns the summary (None on
        the ranks that do not write)."""
        self.bar.close()
        if not self.writes:
            return None
        self.checkpoint()
        summary = self.finish(self.writer)
        self.writer.close()
        return summary

    def run(self, progress=True):
        self.open(progress)
        while not self.finished:
            self.advance()
        return self.close()

    def step(self, generation, writer, fitness=None):
        stats = self.optimizer.step(lambda: self.evaluate(fitness))
        genome = torch.cat([piece.flatten() for piece in self.optimizer.best_string])
        record = {**dataclasses.asdict(stats), "diversity": population_diversity(self.population),
                  **self.setup.task.metrics(genome)}
        self.history.append(record)
        task = self.setup.task
        merit = task.merit(genome) if hasattr(task, "merit") else stats.best  # a raw score behind the fitness
        if self.best is None or merit > self.best.get("merit", self.best["fitness"]):
            self.best = {"genome": genome, "fitness": stats.best, "generation": generation}
            if hasattr(task, "merit"):  # what the policy needs besides its genome, saved in best.pt
                self.best.update(merit=merit, policy_state=task.policy_state())
        solved = getattr(task, "solved", None)
        if self.success_generation is None and solved is not None and solved(genome, stats.best):
            self.success_generation = generation
        if writer is None:
            return
        for key, value in record.items():
            if key not in ("generation", "best_index"):
                writer.add_scalar(f"generation/{key}", float(value), generation)
        writer.add_histogram("fitness", self.last_fitness, generation)

    def checkpoint(self):
        if not self.writes:
            return
        _save_atomically({
            "population": self.population, "optimizer": self.optimizer.state_dict(),
            "history": self.history, "evaluations": self.evaluations, "best": self.best,
            "success_generation": self.success_generation, "seed": self.seed,
            "wall_time": self.wall_time,
            **({"task": self.setup.task.state_dict()} if hasattr(self.setup.task, "state_dict") else {}),
        }, self.folder / "checkpoint.pt")

    def draw_figures(self, writer):
        genome = self.best["genome"]
        figures = {"fitness": fitness_curve(self.history), **self.setup.task.figures(genome, self.history)}
        (self.folder / "figures").mkdir(exist_ok=True)
        for name, figure in figures.items():
            figure.savefig(self.folder / "figures" / f"{name}.png", dpi=100)
            writer.add_figure(f"figures/{name}", figure, len(self.history))

    def finish(self, writer):
        task, genome = self.setup.task, self.best["genome"]
        _save_atomically({**self.best, "recipe": self.setup.recipe}, self.folder / "best.pt")
        if self.setup.run.figures:
            self.draw_figures(writer)
        summary = {
            "task": self.setup.recipe["task"]["name"], "optimizer": self.setup.recipe["optimizer"]["name"],
            "seed": self.seed, "generations": len(self.history), "evaluations": self.evaluations,
            "best_fitness": self.best["fitness"], "best_generation": self.best["generation"],
            "wall_time_s": round(self.wall_time, 3),
            **(task.summary(genome, self.best["policy_state"]) if "policy_state" in self.best else task.summary(genome)),
        }
        if hasattr(task, "solved"):
            summary["success_generation"] = self.success_generation
        (self.folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary
