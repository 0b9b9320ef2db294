"""Recipes: every key checked before any work, overrides, and the resolved dump round trip."""
from pathlib import Path

import pytest
import torch

from neuroevo import checkpoint, cli
from neuroevo.files import save
from neuroevo.recipe import RecipeError, dump_recipe, load_recipe, parse_override
from neuroevo.resolve import resolve
from neuroevo.run import Run

RECIPE_DIR = Path(__file__).parent.parent / "recipes"
RECIPES = sorted(RECIPE_DIR.glob("*.toml"))
# The shipped recipes by task, named: a recipe added or removed is named here too.
CART_POLE_RECIPES = {
    "double_pole", "double_pole_cmaes", "double_pole_nonmarkov_recurrent_cmaes",
    "double_pole_nonmarkov_recurrent_mga", "double_pole_nonmarkov_recurrent_snes",
    "double_pole_random_search", "double_pole_sga", "double_pole_standard",
    "double_pole_standard_cmaes", "double_pole_standard_linear", "double_pole_standard_nonmarkov",
    "double_pole_standard_snes", "double_pole_tuned", "single_pole", "single_pole_sga"}
ARM_RECIPES = {"arm1_bp", "arm1_mga", "arm2_bp", "arm2_bp_blackbox", "arm2_bp_mismatch",
               "arm2_bp_quantized", "arm2_mga", "arm2_mga_blackbox", "arm2_mga_quantized"}
GYMNASIUM_RECIPES = {"gym_acrobot_mga", "gym_cartpole_mga", "gym_lunarlander_mga",
                     "gym_lunarlander_snes", "gym_mountaincar_mga", "gym_pendulum_mga",
                     "gym_pendulum_snes"}
# the Gymnasium task on the MuJoCo envs (tests/test_mujoco.py runs each)
MUJOCO_RECIPES = {"mujoco_halfcheetah_ars", "mujoco_halfcheetah_cmaes", "mujoco_halfcheetah_mga",
                  "mujoco_halfcheetah_snes", "mujoco_hopper_ars", "mujoco_hopper_mga",
                  "mujoco_hopper_snes", "mujoco_swimmer_ars", "mujoco_swimmer_cmaes", "mujoco_swimmer_mga",
                  "mujoco_swimmer_snes", "mujoco_walker2d_ars", "mujoco_walker2d_snes"}
SYSID_RECIPES = {"sysid_asaga", "sysid_mga", "sysid_sga"}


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


def test_the_shipped_recipes_are_the_named_ones_by_task():
    """Every shipped recipe, by its task: a recipe added, removed or renamed is named above."""
    by_task = {}
    for path in RECIPES:
        by_task.setdefault(load_recipe(path)["task"]["name"], set()).add(path.stem)
    assert by_task == {"cart_pole": CART_POLE_RECIPES, "arm": ARM_RECIPES,
                       "gymnasium": GYMNASIUM_RECIPES | MUJOCO_RECIPES, "system_identification": SYSID_RECIPES}


def test_every_shipped_recipe_resolves_and_round_trips(tmp_path):
    for path in RECIPES:
        setup = resolve(load_recipe(path))
        again = resolve(load_recipe(write(tmp_path, dump_recipe(setup.recipe))))
        assert again.recipe == setup.recipe, path.name


def test_every_shipped_cart_pole_recipe_has_the_robust_success_test():
    """A success must not rest on the rounding of one trajectory (docs/design.md): every
    cart-pole recipe asks for perturbed starts, none wider than 1e-6 rad."""
    recipes = {path.stem: load_recipe(path) for path in RECIPES}
    cart_poles = {stem: resolve(recipe).task for stem, recipe in recipes.items()
                  if recipe["task"]["name"] == "cart_pole"}
    assert set(cart_poles) == CART_POLE_RECIPES
    for task in cart_poles.values():
        assert task.robust_starts >= 4 and 0 < task.robust_perturbation <= 1e-6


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
    (("max_steps = 50", 'max_steps = 50\nrollout = "fused"'),
     r'^task.rollout = "fused" is now "compiled"; write rollout = "compiled" in the recipe$'),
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


OLD_ROLLOUT = ('neuroevo: error: task.rollout = "fused" is now "compiled"; '
               'write rollout = "compiled" in the recipe')


def refused_line(argv, capsys):
    """The one line ``cli.main(argv)`` writes to stderr as it exits with status 2."""
    code = cli.main(argv)
    lines = capsys.readouterr().err.splitlines()
    assert code == 2 and len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize("recipe", ["single_pole", "arm1_mga"])
def test_the_old_name_of_the_compiled_rollout_is_refused_in_one_line(recipe, tmp_path, capsys):
    """``rollout = "fused"``, the compiled rollout's former name, is refused before any folder
    is made, with one line giving the value to write; ``"auto"`` is the default."""
    path, out = RECIPE_DIR / f"{recipe}.toml", tmp_path / "out"
    argv = ["run", str(path), "--out", str(out), "--quiet", "--set", "task.rollout=fused"]
    assert refused_line(argv, capsys) == OLD_ROLLOUT
    assert not out.exists()
    assert resolve(load_recipe(path)).recipe["task"]["rollout"] == "auto"
    assert resolve(load_recipe(path, ["task.rollout=eager"])).task.rollout == "eager"


def test_a_run_written_with_the_old_rollout_name_is_refused_on_resume_in_one_line(tmp_path, capsys):
    """A run folder from before the rename (its recipe.toml, and its checkpoint's recipe and
    fingerprint, say ``rollout = "fused"``) is refused on --resume with the same line, and
    nothing in it changes."""
    folder = tmp_path / "run"
    assert cli.main(["run", str(RECIPE_DIR / "single_pole.toml"), "--out", str(folder),
                     "--quiet", "--set", "run.generations=1", "--set", "population.size=10",
                     "--set", "task.max_steps=50", "--set", "run.figures=false"]) == 0
    saved = torch.load(folder / "checkpoint.pt", weights_only=True)
    saved["recipe"]["task"]["rollout"] = "fused"
    saved["fingerprint"] = checkpoint.fingerprint(saved["recipe"])
    save(saved, folder / "checkpoint.pt")
    save(dump_recipe(saved["recipe"]), folder / "recipe.toml")
    before = {path: path.read_bytes() for path in folder.rglob("*") if path.is_file()}
    capsys.readouterr()
    assert refused_line(["run", "--resume", str(folder), "--set", "run.generations=2", "--quiet"],
                        capsys) == OLD_ROLLOUT
    assert {path: path.read_bytes() for path in folder.rglob("*") if path.is_file()} == before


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
