"""Recipes: every key checked before any work, overrides, and the resolved dump round trip."""
from pathlib import Path

import pytest

from neuroevo.recipe import RecipeError, dump_recipe, load_recipe, parse_override
from neuroevo.run import Run, resolve

RECIPES = sorted(Path(__file__).parent.parent.joinpath("recipes").glob("*.toml"))


def write(tmp_path, text):
    path = tmp_path / "r.toml"
    path.write_text(text)
    return path


BASE = """
[task]
name = "cart_pole"
max_steps = 50
[population]
size = 10
[optimizer]
name = "mga"
bounds = [-10.0, 10.0]
[run]
generations = 2
"""


def test_every_shipped_recipe_resolves_and_round_trips():
    assert len(RECIPES) >= 7
    for path in RECIPES:
        setup = resolve(load_recipe(path))
        again = resolve(load_recipe_text(dump_recipe(setup.recipe)))
        assert again.recipe == setup.recipe, path.name


def test_every_shipped_cart_pole_recipe_has_the_robust_success_test():
    """A success must not rest on the rounding of one trajectory (docs/design.md): every
    cart-pole recipe asks for perturbed starts, none wider than 1e-6 rad."""
    recipes = [load_recipe(path) for path in RECIPES]
    cart_poles = [resolve(recipe).task for recipe in recipes if recipe["task"]["name"] == "cart_pole"]
    assert len(cart_poles) >= 10
    for task in cart_poles:
        assert task.robust_starts >= 4 and 0 < task.robust_perturbation <= 1e-6


def load_recipe_text(text):
    import tempfile
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    return load_recipe(f.name)


@pytest.mark.parametrize("edit,message", [
    (("[run]", "[runs]"), r"unknown table \[runs\] \(did you mean 'run'\?\)"),
    (("max_steps = 50", "max_step = 50"), r"unknown key task.max_step \(did you mean 'max_steps'\?\)"),
    (("size = 10", "sise = 10"), "unknown key population.sise"),
    (("generations = 2", "generation = 2"), "unknown key run.generation"),
    (("bounds = [-10.0, 10.0]", "bounds = [-10.0, 10.0]\npm_0 = 0.5"), r"unknown key optimizer.pm_0 \(did you mean 'pm0'\?\)"),
    (("max_steps = 50", "max_steps = 'long'"), "task.max_steps must be an integer"),
    (("max_steps = 50", "max_steps = 50.0"), "task.max_steps must be an integer"),
    (("generations = 2", "generations = true"), "run.generations must be an integer"),
    (("generations = 2", "generations = 0"), r"run.generations must be an integer in \[1, 1000000000\], got 0"),
    (("size = 10", "size = 1"), r"population.size must be an integer in \[2, 1000000\]"),
    (('name = "mga"', 'name = "mgaa"'), "optimizer.name must be one of"),
    (('name = "cart_pole"', 'name = "cartpole"'), "task.name must be one of"),
    (("bounds = [-10.0, 10.0]", "bounds = [-10.0, 10.0]\npm0 = 1.5"), r"^optimizer.pm0 must be in"),
    (("bounds = [-10.0, 10.0]", "bounds = [10.0, -10.0]"), r"^optimizer.bounds must be a pair \(lo, hi\) of finite numbers with lo < hi"),
    (("max_steps = 50", "poles = 3"), r"^task.poles must be one of 1, 2, got 3"),
    (("bounds = [-10.0, 10.0]", ""), "real genomes need population.init_range or optimizer.bounds"),
    (("[task]", "[task]\nname2 = 1"), "unknown key task.name2"),
])
def test_bad_recipes_fail_before_any_work_naming_the_key(tmp_path, edit, message):
    recipe = write(tmp_path, BASE.replace(*edit))
    with pytest.raises(RecipeError, match=message):
        Run.start(recipe, tmp_path / "run")
    assert not (tmp_path / "run").exists()  # nothing was written


def test_invalid_toml_and_missing_files_are_clear(tmp_path):
    with pytest.raises(RecipeError, match="not valid TOML"):
        load_recipe(write(tmp_path, "[task\n"))
    with pytest.raises(RecipeError, match="no recipe at"):
        load_recipe(tmp_path / "missing.toml")
    with pytest.raises(RecipeError, match="task.name is required"):
        load_recipe(write(tmp_path, BASE.replace('name = "cart_pole"', "")))


def test_overrides_are_read_as_toml_values():
    assert parse_override("optimizer.pm0=0.7") == ("optimizer", "pm0", 0.7)
    assert parse_override("run.stop_on_success = false") == ("run", "stop_on_success", False)
    assert parse_override("population.init_range=[-1, 1]") == ("population", "init_range", [-1, 1])
    assert parse_override("optimizer.mutation=gene") == ("optimizer", "mutation", "gene")
    for bad in ("pm0=0.7", "optimiser.pm0=1", "optimizer.pm0"):
        with pytest.raises(RecipeError, match="section.key=value"):
            parse_override(bad)


def test_overrides_apply_and_resolve_fills_defaults(tmp_path):
    recipe = load_recipe(write(tmp_path, BASE), ["optimizer.k=3.0", "task.poles=2"])
    setup = resolve(recipe)
    assert setup.optimizer_kwargs["k"] == 3.0 and setup.task.poles == 2
    assert setup.recipe["optimizer"]["pm_low"] == 0.03  # a default, written out
    assert setup.recipe["task"]["initial_angle"] == 0.1
