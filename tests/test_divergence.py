"""A run in which every controller diverged says so and exits with status 3, and summary.json
stays strict JSON: a non-finite figure of merit is null, its key listed in ``non_finite``."""
import json
from pathlib import Path

import pytest
import torch

from neuroevo import cli
from neuroevo.tasks import CartPoleTask

RECIPE = Path(__file__).parent.parent / "recipes" / "single_pole.toml"
SMALL = ["--set", "population.size=6", "--set", "run.generations=2", "--set", "task.max_steps=20",
         "--set", "task.figure_steps=5"]


def strict(text):
    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")
    return json.loads(text, parse_constant=refuse)


def test_a_run_where_every_controller_failed_exits_3_and_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(CartPoleTask, "fitness", lambda self, population: torch.zeros(len(population),
                                                                                      dtype=torch.float64))
    assert cli.main(["run", str(RECIPE), "--out", str(tmp_path / "run"), "--quiet", *SMALL]) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "every controller diverged" in err[0]
    summary = strict((tmp_path / "run" / "summary.json").read_text())
    assert summary["diverged"] is True and summary["best_fitness"] == 0


def test_non_finite_figures_are_null_and_flagged(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(CartPoleTask, "summary", lambda self, genome: {
        "balance_steps": float("inf"), "nested": {"error": float("nan"), "fine": 1.0}})
    assert cli.main(["run", str(RECIPE), "--out", str(tmp_path / "run"), "--quiet", *SMALL]) == 3
    summary = strict((tmp_path / "run" / "summary.json").read_text())
    assert summary["balance_steps"] is None and summary["nested"] == {"error": None, "fine": 1.0}
    assert summary["non_finite"] == ["balance_steps", "nested.error"] and summary["diverged"] is True


def test_a_healthy_run_is_not_flagged(tmp_path, capsys):
    assert cli.main(["run", str(RECIPE), "--out", str(tmp_path / "run"), "--quiet", *SMALL]) == 0
    summary = strict((tmp_path / "run" / "summary.json").read_text())
    assert summary["diverged"] is False and summary["non_finite"] == [] and summary["best_fitness"] > 0
    assert capsys.readouterr().err == ""


def test_the_diversity_of_big_float32_genes_is_finite():
    """Genes spread near float32's largest value overflow a float32 standard deviation; the
    logged diversity must not be inf."""
    from neuroevo.genomes import population_diversity
    population = (torch.rand(100, 120, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 1e37
    assert population_diversity(population) == pytest.approx(1e37 / 3**0.5, rel=0.05)
