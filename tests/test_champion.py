"""``run.champion = "centre"``: a generation's champion is the optimizer's centre, the string its
population was drawn around (as the ARS paper tests theta), instead of its fittest string."""
import pytest
import torch

from neuroevo import ARSOptimizer, CMAESOptimizer, MGAOptimizer, SNESOptimizer
from neuroevo.checkpoint import changed_keys, fingerprint
from neuroevo.recipe import RECIPES, RecipeError, load_recipe
from neuroevo.resolve import resolve
from neuroevo.run import Run

GYM = """
[task]
name = "gymnasium"
env_id = "CartPole-v1"
max_episode_steps = 40
policy = "linear"
normalize_observations = true
test_episodes = 2
{success}
[population]
size = 6
init_range = [-1.0, 1.0]
[optimizer]
name = "ars"
step_size = 0.5
noise = 0.3
[run]
generations = 4
stop_on_success = false
figures = false
champion = "{champion}"
"""


def gym_recipe(tmp_path, champion="centre", success=""):
    path = tmp_path / f"{champion}.toml"
    path.write_text(GYM.format(champion=champion, success=success))
    return path


@pytest.mark.parametrize("cls, kwargs", [(ARSOptimizer, dict(noise=0.2)), (SNESOptimizer, dict(sigma0=0.2)),
                                         (CMAESOptimizer, dict(sigma0=0.2))])
def test_the_centre_is_what_the_population_is_drawn_around(cls, kwargs):
    population = torch.zeros(4000, 3, dtype=torch.float64)
    optimizer = cls(population, init_range=(-1.0, 3.0), generator=torch.Generator().manual_seed(0), **kwargs)
    assert torch.equal(optimizer.centre, torch.ones(3, dtype=torch.float64))
    optimizer.step(-(population - torch.tensor([2.0, 0.0, 1.0], dtype=torch.float64)).square().sum(1))
    moved = optimizer.centre
    assert not torch.equal(moved, torch.ones(3, dtype=torch.float64))
    # the next population is drawn around the moved centre: its rows' mean within 5 standard errors
    torch.testing.assert_close(population.mean(0), moved, rtol=0, atol=5 * 0.2 * 4000 ** -0.5 * 3)


def test_a_genetic_optimizer_has_no_centre_and_a_recipe_asking_for_it_is_refused(tmp_path):
    assert MGAOptimizer(torch.zeros(4, 3), bounds=(-1.0, 1.0)).centre is None
    recipe = load_recipe(gym_recipe(tmp_path))
    recipe["optimizer"] = {"name": "mga", "mutation_scale": 0.3}
    with pytest.raises(RecipeError, match=r'run.champion = "centre" needs an optimizer .* mga has none'):
        resolve(recipe)
    with pytest.raises(RecipeError, match=r"run.champion must be one of 'fittest', 'centre', got 'mean'"):
        resolve(load_recipe(gym_recipe(tmp_path), ["run.champion=mean"]))


def test_each_generation_tests_the_centre_it_was_drawn_around_and_the_best_is_the_top_centre(tmp_path):
    run = Run.start(gym_recipe(tmp_path), tmp_path / "run", seed=0)
    run.open(progress=False)
    task, centres = run.setup.task, []
    try:
        while not run.finished:
            centres.append(run.optimizer.centre.float())
            run.advance()
            statistics = task.policy_state()  # those the generation was evaluated with
            assert run.history[-1]["return_test"] == task.test_return(centres[-1], statistics).mean()
    finally:
        run.stop()
    assert torch.equal(centres[0], torch.zeros(4 * 2))  # ARS starts at theta = 0
    returns = [h["return_test"] for h in run.history]
    top = returns.index(max(returns))
    assert torch.equal(run.best["genome"], centres[top]) and run.best["merit"] == returns[top]
    assert not any(torch.equal(run.best["genome"], row) for row in run.population.float())


@pytest.mark.parametrize("champion", ["fittest", "centre"])
def test_the_success_test_plays_the_champion(tmp_path, champion):
    """Any return passes: the first generation's champion solves, the centre theta = 0 or the
    fittest perturbed policy."""
    run = Run.start(gym_recipe(tmp_path, champion, "success_return = -1.0"), tmp_path / champion, seed=0,
                    overrides=["run.stop_on_success=true"])
    summary = run.run(progress=False)
    assert summary["success_generation"] == 0 and summary["episodes_to_success"] == 6
    assert summary["generations"] == 1
    best = torch.load(tmp_path / champion / "best.pt", weights_only=True)["genome"]
    assert torch.equal(best, torch.zeros(8)) == (champion == "centre")


def test_a_plain_task_s_centre_is_scored_by_its_own_fitness_uncounted(tmp_path):
    overrides = ["run.champion=centre", "run.generations=3", "run.figures=false", "population.size=8",
                 "task.max_steps=300", "optimizer.sigma0=0.5"]
    run = Run.start(RECIPES / "double_pole_standard_snes.toml", tmp_path / "run", seed=0, overrides=overrides)
    run.open(progress=False)
    centres = []
    try:
        while not run.finished:
            centres.append(run.optimizer.centre.to(run.population.dtype))
            run.advance()
    finally:
        run.stop()
    best = run.best
    assert "merit" not in best and run.evaluations == 3 * 8
    assert any(torch.equal(best["genome"], centre) for centre in centres)
    assert best["fitness"] == float(run.setup.task.fitness(best["genome"].unsqueeze(0))[0])


@pytest.mark.parametrize("section, key, new", [("run", "champion", "centre"), ("task", "reward_shift", 1.0)])
def test_a_run_folder_from_before_a_key_was_added_resumes_with_its_fingerprint(section, key, new):
    recipe = resolve(load_recipe(RECIPES / "gym_cartpole_mga.toml")).recipe
    older = {**recipe, section: {k: v for k, v in recipe[section].items() if k != key}}
    assert key in recipe[section] and recipe[section][key] != new
    assert fingerprint(older) == fingerprint(recipe) and changed_keys(older, recipe) == []
    newer = {**recipe, section: {**recipe[section], key: new}}
    assert fingerprint(newer) != fingerprint(recipe) and changed_keys(older, newer) == [f"{section}.{key}"]

