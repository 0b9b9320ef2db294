"""The backpropagation baseline (issue 5): its gradient through the arm's rollout, its
training, its resume, and the constrained arms where that gradient is gone or wrong."""
import json
from pathlib import Path

import pytest
import torch

from neuroevo.optim.backprop import BackpropOptimizer, NoGradientError
from neuroevo.recipe import RecipeError
from neuroevo.rollouts.eager import tracking_error
from neuroevo.run import Run
from neuroevo.tasks.arm import ArmTask
from plants import TwoLinkArm

RECIPES = Path(__file__).parent.parent / "recipes"
TORQUES = {1: [100.0], 2: [250.0, 100.0]}


def arm(links=1, **settings):
    """A short float64 arm: 50 Euler steps of 10 ms over the first half of eq. (19)'s path."""
    settings = {"dt": 0.01, "duration": 0.5, "dtype": "float64", **settings}
    return ArmTask(links=links, torque_scale=TORQUES[links], **settings)


def weights(task, size=2, scale=2.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    return scale * (2 * torch.rand(size, task.n_genes, generator=g, dtype=torch.float64) - 1)


def pd_controllers(task, gains):
    """Networks that act as PD controllers, one hidden unit per joint: torque_j =
    scale_j f(w f(kp e_j + kd e_dot_j)), for each ``(kp, kd, w)`` of ``gains``."""
    rows = []
    for kp, kd, w in gains:
        hidden = torch.zeros(task.network.n_inputs + 1, task.network.n_hidden, dtype=torch.float64)
        output = torch.zeros(task.network.n_hidden + 1, task.network.n_outputs, dtype=torch.float64)
        for j in range(task.links):
            hidden[j, j], hidden[task.links + j, j], output[j, j] = kp, kd, w
        rows.append(torch.cat((hidden.flatten(), output.flatten())))
    return torch.stack(rows)


def central_differences(task, genome, eps):
    """d/dw of one genome's error integral by central differences, every weight in one batch."""
    steps = eps * torch.eye(task.n_genes, dtype=genome.dtype)
    with torch.no_grad():
        return (task.error_integral(genome + steps) - task.error_integral(genome - steps)) / (2 * eps)


def gradient(task, population, plant=None):
    """d/dw of the summed error integral, autograd through the rollout."""
    x = population.clone().requires_grad_()
    if plant is None:
        loss = task.training_error_integral(x)
    else:
        loss = tracking_error(plant, task.policy(x), task.q_desired[:-1], task.qd_desired[:-1],
                              task.initial_state(len(x)), task.n_steps)
    return torch.autograd.grad(loss.sum(), x)[0]


def open_loop_gradient(task, population):
    """The gradient with the controller's inputs held fixed: they are recorded on the closed
    loop, then replayed as constants (the torques still depend on the weights)."""
    seen, closed_loop_encoder = [], task.encoder

    def recording():
        read = closed_loop_encoder()

        def record(errors):
            seen.append(read(errors).detach())
            return seen[-1]
        return record
    task.encoder = recording
    with torch.no_grad():
        task.error_integral(population)
    del task.encoder
    replay, x = iter(seen), population.clone().requires_grad_()

    def policy(errors):
        tau = task.network(x, next(replay)) * task.scale
        return tau.squeeze(-1) if task.links == 1 else tau
    loss = tracking_error(task.plant, policy, task.q_desired[:-1], task.qd_desired[:-1],
                          task.initial_state(len(x)), task.n_steps)
    return torch.autograd.grad(loss.sum(), x)[0]


def relative(a, b):
    return float((a - b).norm() / b.norm())


@pytest.mark.parametrize("links", [1, 2])
def test_the_gradient_through_the_rollout_matches_finite_differences(links):
    task = arm(links)
    population = weights(task)
    optimizer = BackpropOptimizer(population.clone())
    _, (grad,) = optimizer.loss_gradients(lambda: task.fitness(optimizer.param_groups[0]["params"][0]))
    for i, genome in enumerate(population):  # the loss 1 / fitness is the error integral
        assert relative(grad[i], central_differences(task, genome, 1e-6)) < 1e-6


def test_backprop_lowers_the_tracking_error_on_a_short_budget():
    task = arm(1, duration=1.0, dtype="float32")
    population = weights(task, size=4, scale=1.0).float()
    before = 1 / task.fitness(population)
    optimizer = BackpropOptimizer(population, lr=0.3, bounds=(-10, 10))
    history = [optimizer.step(lambda: task.fitness(population)) for _ in range(15)]
    after = 1 / task.fitness(population)
    assert all(h.n_capped == 0 and h.pm == 0 and h.n_dropped == 0 for h in history)
    assert (after < 0.5 * before).all(), (before, after)  # every network improved on its own
    assert 1 / history[-1].best < 0.2 * (1 / history[0].best)
    assert all(h.grad_norm > 0 for h in history) and len(optimizer.best_string) == 1
    assert population.abs().max() <= 10 and not population.requires_grad


def test_the_default_settings_leave_the_arm_and_its_fitness_as_they_were():
    task = arm(2)
    population = weights(task, size=3)
    plain = 1 / tracking_error(task.plant, task.policy(population), task.q_desired[:-1],
                               task.qd_desired[:-1], task.initial_state(3), task.n_steps)
    assert not task.constrained and task.model is task.plant
    assert torch.equal(task.fitness(population), plain.to(torch.float64))
    assert torch.equal(task.fitness(population.clone().requires_grad_()).detach(), task.fitness(population))


def test_a_black_box_plant_gives_no_gradient_and_backprop_says_so():
    task, plain = arm(2, black_box=True), arm(2)
    population = weights(task, size=3)
    fitness = task.fitness(population.clone().requires_grad_())
    assert not fitness.requires_grad and fitness.grad_fn is None
    assert torch.equal(fitness, plain.fitness(population))  # the values MGA uses are intact
    optimizer = BackpropOptimizer(population)
    with pytest.raises(NoGradientError, match="no gradient with respect to the population"):
        optimizer.step(lambda: task.fitness(population))
    before = population.clone()
    skipping = BackpropOptimizer(population, missing_gradient="skip")
    with pytest.warns(RuntimeWarning, match="left unchanged"):
        first, second = (skipping.step(lambda: task.fitness(population)) for _ in range(2))
    assert torch.equal(population, before) and second.grad_norm == 0 and not second.best_changed
    assert first.best == second.best == float(plain.fitness(before).max())


def test_quantized_encoders_cut_the_gradient_through_the_feedback_loop():
    task, plain = arm(1, encoder_resolution=1e-3), arm(1)
    population = pd_controllers(task, [(20.0, 4.0, 5.0), (10.0, 2.0, 8.0)])  # they track well
    # What the controller reads has zero gradient with respect to the arm's state ...
    errors = torch.tensor([[0.0123, -0.2]], dtype=torch.float64, requires_grad=True)
    read = task.encoder()
    seen = [read(errors), read(errors)]  # steps 0 and 1; the second has a rate
    readings = [task.q_desired[k, 0] - seen[k][0, 0] for k in range(2)]
    for reading in readings:  # angles on the encoder's grid, rates their differences over dt
        assert abs(reading / 1e-3 - torch.round(reading / 1e-3)) < 1e-9
    torch.testing.assert_close(seen[1][0, 1], task.qd_desired[1, 0] - (readings[1] - readings[0]) / task.dt)
    for k in range(2):
        for j in range(2):
            (g,) = torch.autograd.grad(seen[k][0, j], errors, allow_unused=True, retain_graph=True)
            assert g is None or torch.equal(g, torch.zeros_like(g))
    # ... so the gradient backpropagation gets is exactly the open-loop one, the controller's
    # inputs held fixed (on the plain arm the feedback dominates the gradient) ...
    closed = gradient(task, population)
    torch.testing.assert_close(closed, open_loop_gradient(task, population), rtol=1e-12, atol=1e-15)
    assert relative(open_loop_gradient(plain, population), gradient(plain, population)) > 1
    # ... and it does not describe how the quantized arm's error changes with the weights.
    for i, genome in enumerate(population):
        assert relative(closed[i], central_differences(task, genome, 1e-3)) > 0.5
    assert not torch.equal(task.fitness(population), plain.fitness(population))


def test_model_mismatch_takes_the_value_from_the_true_plant_and_the_gradient_from_the_model():
    task, true = arm(2, model_mass_factor=0.5), arm(2)
    population = weights(task, size=3)
    x = population.clone().requires_grad_()
    assert torch.equal(task.fitness(x).detach(), true.fitness(population))
    nominal = TwoLinkArm(m1=5.0, m2=2.5, I1=5 / 12, I2=2.5 / 12, dt=task.dt)
    mismatched = gradient(task, population)
    torch.testing.assert_close(mismatched, gradient(true, population, plant=nominal), rtol=1e-10, atol=0)
    assert relative(mismatched, gradient(true, population)) > 0.1


def test_a_backprop_run_resumes_exactly_like_an_uninterrupted_one(tmp_path):
    small = ["task.dt=0.01", "population.size=4", "run.checkpoint_every=2", "run.figures=false"]
    straight = Run.start(RECIPES / "arm2_bp.toml", tmp_path / "straight", seed=3,
                         overrides=small + ["run.generations=4"]).run(progress=False)
    Run.start(RECIPES / "arm2_bp.toml", tmp_path / "parts", seed=3,
              overrides=small + ["run.generations=2"]).run(progress=False)
    resumed = Run.resume(tmp_path / "parts", ["run.generations=4"]).run(progress=False)
    for key in ("wall_time_s",):
        straight.pop(key), resumed.pop(key)
    assert resumed == straight and straight["evaluations"] == 4 * 4
    a, b = (torch.load(tmp_path / d / "checkpoint.pt", weights_only=True) for d in ("straight", "parts"))
    assert torch.equal(a["population"], b["population"]) and a["history"] == b["history"]
    assert a["history"][0]["grad_norm"] > 0  # logged to TensorBoard with the other stats
    assert json.loads((tmp_path / "parts" / "summary.json").read_text())["optimizer"] == "backprop"


def test_bad_settings_fail_before_any_work(tmp_path):
    with pytest.raises(RecipeError, match=r"^optimizer.lr must be in"):
        Run.start(RECIPES / "arm1_bp.toml", tmp_path / "run", overrides=["optimizer.lr=-0.1"])
    for setting, name in (("encoder_resolution=-1e-3", "encoder_resolution"),
                          ("model_mass_factor=0.0", "model_mass_factor")):
        with pytest.raises(RecipeError, match=name):
            Run.start(RECIPES / "arm1_bp.toml", tmp_path / "run", overrides=[f"task.{setting}"])
    assert not (tmp_path / "run").exists()
    with pytest.raises(TypeError, match="needs a closure"):
        BackpropOptimizer(torch.ones(3, 2)).step(torch.ones(3))
