"""Seed studies: seed lists, the merit table, and a study that resumes where it stopped."""
import json
from pathlib import Path

import pytest

from neuroevo import cli
from neuroevo.recipe import RecipeError
from neuroevo.run import Run
from neuroevo.study import merit_table, parse_seeds

RECIPES = Path(__file__).parent.parent / "recipes"


def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("7") == [7]
    assert parse_seeds("5-6,0,2") == [0, 2, 5, 6]
    for bad in ("a-b", "1-", ""):
        with pytest.raises(RecipeError, match="--seeds"):
            parse_seeds(bad)


def test_merit_table_medians_quartiles_and_success_rate():
    summaries = [{"seed": s, "best": b, "success_generation": g, "estimate": {"p1": p}}
                 for s, b, g, p in [(0, 1.0, 4, 0.5), (1, 2.0, None, 0.7), (2, 3.0, 10, 0.6), (3, 10.0, None, 0.8)]]
    table = merit_table(summaries)
    assert "seed" not in table
    assert table["best"] == {"median": 2.5, "q25": 1.75, "q75": 4.75, "n": 4}  # inclusive quartiles
    assert table["estimate.p1"]["median"] == pytest.approx(0.65)
    assert table["success_generation"] == {"median": 7.0, "q25": 5.5, "q75": 8.5, "n": 2}  # solved runs
    assert table["success_rate"]["median"] == 0.5
    assert "success_rate" not in merit_table([{"best": 1.0}, {"best": 2.0}])  # no success test


def test_a_study_runs_every_seed_writes_its_table_and_skips_finished_seeds(tmp_path):
    out = tmp_path / "study"
    args = ["run", str(RECIPES / "sysid_mga.toml"), "--seeds", "0,1,3", "--out", str(out), "--quiet",
            "--set", "run.generations=4", "--set", "population.size=10", "--set", "run.figures=false"]
    assert cli.main(args) == 0
    study = json.loads((out / "study.json").read_text())
    assert study["seeds"] == [0, 1, 3] and [r["seed"] for r in study["runs"]] == [0, 1, 3]
    assert study["table"]["generations"]["median"] == 4
    text = (out / "study.md").read_text()
    assert "| pole_error |" in text and "sysid_mga.toml, seeds 0,1,3 (3 runs)" in text
    stamp = (out / "seed-1" / "summary.json").stat().st_mtime_ns
    assert cli.main(args) == 0  # again: nothing to run, the same table
    assert (out / "seed-1" / "summary.json").stat().st_mtime_ns == stamp
    assert json.loads((out / "study.json").read_text())["table"] == study["table"]


def test_a_study_given_more_generations_runs_its_seeds_on_to_the_end_of_the_longer_study(tmp_path, same_end):
    args = ["run", str(RECIPES / "sysid_mga.toml"), "--seeds", "0,1", "--quiet", "--set", "population.size=10",
            "--set", "run.figures=false", "--set", "run.checkpoint_every=2"]
    assert cli.main(args + ["--out", str(tmp_path / "whole"), "--set", "run.generations=5"]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "parts"), "--set", "run.generations=3"]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "parts"), "--set", "run.generations=5"]) == 0
    for seed in (0, 1):
        same_end(tmp_path / "parts" / f"seed-{seed}", tmp_path / "whole" / f"seed-{seed}")
    study = json.loads((tmp_path / "parts" / "study.json").read_text())
    assert study["table"]["generations"]["median"] == 5


@pytest.mark.parametrize("recipe, budget", [
    ("single_pole.toml", ["task.max_steps=1000", "run.generations=5", "population.size=30"]),
    pytest.param("double_pole.toml", ["task.max_steps=400", "run.generations=4", "population.size=20"],
                 marks=pytest.mark.slow),
    pytest.param("arm2_mga.toml", ["task.dt=0.01", "run.generations=3", "population.size=12"],
                 marks=pytest.mark.slow),
    ("sysid_mga.toml", ["run.generations=4", "population.size=10"]),
])
@pytest.mark.slow  # whole studies
def test_seeds_run_together_end_exactly_as_each_seed_alone(recipe, budget, tmp_path, same_end):
    overrides = ["run.figures=false"]
    args = ["run", str(RECIPES / recipe), "--seeds", "0-2", "--quiet",
            *sum((["--set", s] for s in budget + overrides), [])]
    assert cli.main(args + ["--out", str(tmp_path / "together")]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "alone"), "--one-at-a-time"]) == 0
    for seed in range(3):
        same_end(tmp_path / "together" / f"seed-{seed}", tmp_path / "alone" / f"seed-{seed}")
    runs = json.loads((tmp_path / "together" / "study.json").read_text())["runs"]
    assert len({r["best_fitness"] for r in runs}) > 1  # the seeds really are different runs


@pytest.mark.slow  # 4 seeds, twice
def test_a_stopped_study_run_together_resumes_to_the_same_end(tmp_path, same_end):
    recipe = RECIPES / "single_pole.toml"
    budget = ["task.max_steps=3000", "population.size=30", "run.figures=false",
              "run.checkpoint_every=1", "run.generations=6"]
    args = ["run", str(recipe), "--seeds", "0-3", "--quiet", *sum((["--set", s] for s in budget), [])]
    assert cli.main(args + ["--out", str(tmp_path / "whole")]) == 0
    parts = tmp_path / "parts"
    assert cli.main([*args[:2], "--seeds", "0,2", *args[4:], "--out", str(parts)]) == 0
    for seed in (1, 3):  # stopped after 2 generations: a checkpoint, no summary
        run = Run.start(recipe, parts / f"seed-{seed}", seed, budget)
        run.open(progress=False)
        run.advance()
        run.advance()
        run.stop()
        assert (parts / f"seed-{seed}" / "checkpoint.pt").exists()
    assert cli.main(args + ["--out", str(parts)]) == 0
    for seed in range(4):
        same_end(parts / f"seed-{seed}", tmp_path / "whole" / f"seed-{seed}")
