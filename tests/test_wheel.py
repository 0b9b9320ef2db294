"""Packaging: the shipped recipes are found by name, and the built wheel runs one by name in a
fresh virtual environment outside the checkout."""
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch

from neuroevo.recipe import RECIPES, RecipeError, find_recipe, load_recipe

REPO = Path(__file__).resolve().parent.parent


def test_a_name_is_the_shipped_recipe_and_a_path_is_itself(tmp_path, monkeypatch):
    assert RECIPES == REPO / "recipes"  # in a checkout (and an editable install), the repository's
    assert find_recipe("single_pole") == RECIPES / "single_pole.toml"
    assert load_recipe("single_pole") == load_recipe(REPO / "recipes" / "single_pole.toml")
    assert find_recipe(tmp_path / "mine.toml") == tmp_path / "mine.toml"  # not looked up by name
    monkeypatch.chdir(tmp_path)
    (tmp_path / "single_pole").touch()
    assert find_recipe("single_pole") == Path("single_pole")  # an existing file wins over the name


def test_an_unknown_name_lists_the_shipped_recipes():
    with pytest.raises(RecipeError, match=r"did you mean 'single_pole'.*shipped recipes: .*double_pole,"):
        load_recipe("single_poles")


@pytest.mark.slow
def test_the_wheel_runs_a_shipped_recipe_by_name_in_a_fresh_venv(tmp_path):
    # Built from a copy: setuptools keeps its build/ folder in the tree it builds and reuses it,
    # so a module deleted from the checkout since an earlier build would still be in the wheel.
    source = tmp_path / "source"
    for folder in ("neuroevo", "plants", "recipes"):
        shutil.copytree(REPO / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "-w", tmp_path / "dist", source], check=True)
    wheel, = (tmp_path / "dist").glob("*.whl")

    # pyproject.toml lists the packages by name: a new one left out of the list fails here
    shipped = set(zipfile.ZipFile(wheel).namelist())
    expected = {path.relative_to(source).as_posix() for folder in ("neuroevo", "plants")
                for path in (source / folder).rglob("*.py")}
    expected |= {f"neuroevo/recipes/{path.name}" for path in (source / "recipes").glob("*.toml")}
    assert expected <= shipped, sorted(expected - shipped)

    # A fresh venv, no PYTHONPATH. neuroevo comes from the wheel alone; its dependencies (torch
    # and the rest, already installed and pinned for this suite) are reached through a .pth line
    # naming this suite's site-packages, which saves installing torch again (20 s). Python reads
    # no .pth file of that folder, so the checkout's editable neuroevo stays out of reach (and
    # the test checks where neuroevo is imported from). A clean install with the dependencies
    # from the index is what `pip install neuroevo-*.whl -c constraints.txt` does by hand.
    venv = tmp_path / "venv"
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", venv], check=True)
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          env=env, capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "suite_dependencies.pth").write_text(str(Path(torch.__file__).parent.parent) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps",
                    wheel], check=True, env=env)

    work = tmp_path / "work"
    work.mkdir()
    # the package that runs is the installed one, its recipes inside it (found without importing torch)
    where = subprocess.run([python, "-c", "import importlib.util; print(importlib.util.find_spec('neuroevo').origin)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True)
    package = Path(where.stdout.strip()).parent
    assert package.is_relative_to(venv) and (package / "recipes" / "single_pole.toml").is_file()
    result = subprocess.run([venv / "bin" / "neuroevo", "run", "single_pole", "--set", "run.generations=2"],
                            cwd=work, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    summary = json.loads((work / "runs" / "single_pole-seed0" / "summary.json").read_text())
    assert summary["generations"] == 2 and summary["evaluations"] == 200
