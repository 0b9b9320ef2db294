"""The contract every dynamic plant keeps (docs/design.md section 1.3), checked over a registry."""

import itertools
import math

import pytest
import torch
from plant_checks import rollout

import plants
from plants import DoublePole, ODEPlant, OneLinkArm, SinglePole, TwoLinkArm
from plants import _base as plants_base

PLANTS = [SinglePole, DoublePole, OneLinkArm, TwoLinkArm]
INTEGRATORS = ["euler", "rk4"]
CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def input_shape(plant, batch_shape):
    return tuple(batch_shape) + ((plant.n_inputs,) if plant.n_inputs > 1 else ())


def random_run(plant, batch_shape, n_steps, seed=0, dtype=torch.float64):
    """Random start states (small angles and rates) and random inputs for `plant`."""
    generator = torch.Generator().manual_seed(seed)
    state = 0.2 * torch.randn(*batch_shape, plant.n_state, generator=generator, dtype=dtype)
    inputs = torch.randn(
        n_steps, *input_shape(plant, batch_shape), generator=generator, dtype=dtype
    )
    return state, inputs


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("batch_shape", [(7,), (2, 3)])
@pytest.mark.parametrize("plant_class", PLANTS)
def test_batched_rollout_equals_single_rollouts(plant_class, batch_shape, integrator):
    plant = plant_class(integrator=integrator)
    state, inputs = random_run(plant, batch_shape, n_steps=20)
    batched = rollout(plant, state, inputs)
    for index in itertools.product(*map(range, batch_shape)):
        single = rollout(plant, state[index], inputs[(slice(None),) + index])
        torch.testing.assert_close(batched[(slice(None),) + index], single, rtol=0, atol=1e-12)


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("plant_class", PLANTS)
def test_three_step_rollout_passes_gradcheck(plant_class, integrator):
    plant = plant_class(integrator=integrator)
    state, inputs = random_run(plant, (2,), n_steps=3)
    state.requires_grad_(True)
    inputs.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda s, u: rollout(plant, s, u), (state, inputs))


@pytest.mark.parametrize("plant_class", PLANTS)
def test_float32_in_float32_out_and_input_may_be_a_number_for_one_state(plant_class):
    plant = plant_class()
    state, inputs = random_run(plant, (5,), n_steps=1, dtype=torch.float32)
    assert plant.step(state, inputs[0]).dtype == torch.float32
    if plant.n_inputs == 1:
        assert plant.step(state[0], 1.5).shape == (plant.n_state,)


@CUDA
@pytest.mark.parametrize("plant_class", PLANTS)
def test_rollout_on_cuda_matches_cpu(plant_class):
    plant = plant_class(integrator="rk4")
    state, inputs = random_run(plant, (5,), n_steps=10)
    on_cuda = rollout(plant, state.cuda(), inputs.cuda())
    assert on_cuda.device.type == "cuda"
    torch.testing.assert_close(on_cuda.cpu(), rollout(plant, state, inputs), rtol=1e-12, atol=1e-12)
    assert plant.step(state.float().cuda(), inputs[0].float().cuda()).dtype == torch.float32


@pytest.mark.parametrize("plant_class", PLANTS)
def test_wrong_state_width_raises_with_expected_and_got(plant_class):
    plant = plant_class()
    state = torch.zeros(3, plant.n_state + 1)
    with pytest.raises(
        ValueError, match=rf"\(\.\.\., {plant.n_state}\).*got \(3, {plant.n_state + 1}\)"
    ):
        plant.step(state, torch.zeros(input_shape(plant, (3,))))


@pytest.mark.parametrize("plant_class", PLANTS)
def test_input_shape_not_matching_the_state_batch_raises(plant_class):
    plant = plant_class()
    state = torch.zeros(3, plant.n_state)
    wrong = torch.zeros(input_shape(plant, (4,)))
    with pytest.raises(ValueError, match=rf"input u must have shape \({3},.*got \(4"):
        plant.step(state, wrong)
    with pytest.raises(ValueError, match="input u"):
        plant.derivative(state, wrong)


@pytest.mark.parametrize("plant_class", PLANTS)
def test_nan_state_propagates_without_error(plant_class):
    plant = plant_class()
    state = torch.zeros(2, plant.n_state)
    state[0, 0] = math.nan
    next_state = plant.step(state, torch.zeros(input_shape(plant, (2,))))
    assert next_state[0].isnan().any() and next_state[1].isfinite().all()


@pytest.mark.parametrize(
    "plant_class, argument, value",
    [(plant_class, "dt", value) for plant_class in PLANTS for value in (0.0, -0.01, math.nan)]
    + [
        (SinglePole, "M", 0.0),
        (SinglePole, "m", -0.1),
        (SinglePole, "l", 0.0),
        (SinglePole, "angle_limit", 0.0),
        (DoublePole, "m1", 0.0),
        (DoublePole, "m2", -0.01),
        (DoublePole, "l2", 0.0),
        (DoublePole, "track_limit", -2.4),
        (OneLinkArm, "m", 0.0),
        (OneLinkArm, "l", -1.0),
        (TwoLinkArm, "m2", 0.0),
        (TwoLinkArm, "I1", 0.0),
        (TwoLinkArm, "l1", math.inf),
    ],
)
def test_bad_constructor_value_raises_naming_the_argument(plant_class, argument, value):
    with pytest.raises(ValueError, match=rf"^{argument} must be"):
        plant_class(**{argument: value})


@pytest.mark.parametrize("plant_class", PLANTS)
def test_unknown_integrator_raises(plant_class):
    with pytest.raises(ValueError, match="integrator must be one of"):
        plant_class(integrator="midpoint")


@pytest.mark.parametrize("plant_class", PLANTS)
def test_defaults_are_the_papers_step_and_integrator(plant_class):
    plant = plant_class()
    assert (plant.dt, plant.integrator) == (0.01, "euler")
    assert len(plant.state_names) == plant.n_state


class DampedOscillator(ODEPlant):
    """A user's plant on the public bases: a unit mass on a spring k with damping c, forced by
    u, x'' = -k x - c x' + u. Only the state metadata, the parameters and `_derivative`."""

    n_state, n_inputs, state_names = 2, 1, ("x", "x_dot")

    def __init__(self, *, k=4.0, c=0.4, dt=0.01, integrator="rk4"):
        super().__init__(dt=dt, integrator=integrator)
        self._set_positive(k=k, c=c)

    def _derivative(self, state, u):
        x, x_dot = state.unbind(-1)
        return torch.stack((x_dot, -self.k * x - self.c * x_dot + u), -1)


def test_the_plant_bases_are_exported_by_plants():
    assert (plants.ODEPlant, plants.CartPole) == (plants_base.ODEPlant, plants_base.CartPole)
    assert {"ODEPlant", "CartPole"} <= set(plants.__all__)


def test_a_users_plant_on_the_public_base_follows_its_closed_form_solution():
    """Unforced, x(t) = e^(-g t) (x0 cos(w t) + (v0 + g x0) / w sin(w t)) with g = c / 2 and
    w = sqrt(k - g^2); RK4 at 10 ms stays within 5e-8 of it over 3 s (measured 8.7e-9; Euler
    6e-2). One Euler step is state + dt x'; the base checks the parameters and the shapes."""
    plant = DampedOscillator()
    state0 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, -2.0]], dtype=torch.float64)
    state = state0
    for _ in range(300):
        state = plant.step(state, torch.zeros(3, dtype=torch.float64))
    t, g = 3.0, plant.c / 2
    w = math.sqrt(plant.k - g**2)
    x0, v0 = state0.unbind(-1)
    b = (v0 + g * x0) / w
    x = math.exp(-g * t) * (x0 * math.cos(w * t) + b * math.sin(w * t))
    x_dot = math.exp(-g * t) * (v0 * math.cos(w * t) - (w * x0 + g * b) * math.sin(w * t))
    torch.testing.assert_close(state, torch.stack((x, x_dot), -1), rtol=0, atol=5e-8)

    euler = DampedOscillator(integrator="euler")
    u = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    expected = state0 + 0.01 * torch.stack((v0, -4.0 * x0 - 0.4 * v0 + u), -1)
    torch.testing.assert_close(euler.step(state0, u), expected, rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match=r"^k must be a finite positive number"):
        DampedOscillator(k=-1.0)
    with pytest.raises(ValueError, match=r"state must have shape \(\.\.\., 2\) ordered \('x', 'x_dot'\)"):
        plant.step(torch.zeros(3, 3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
