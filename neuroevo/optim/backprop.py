"""The backpropagation baseline: Adam on the loss a task's fitness defines, with the gradient
taken through the whole differentiable rollout (backpropagation through time).

The paper trains its neurocontrollers with MGA because "when there exist certain constraints,
BP cannot be applied" (abstract, section 5). ``BackpropOptimizer`` is the gradient method it
is compared against: it plugs into the same run loop as the genetic optimizers. It takes the
same ``(P, n_weights)`` population, P independent networks from their own random initial
weights, and ``step(closure)`` calls the closure (the run's evaluation of the task's fitness)
with autograd on, turns the fitness into a loss, backpropagates, and moves every network by
one Adam step in place. The loss is the sum over individuals, so each network gets the
gradient of its own loss and its own Adam moments: P separate training runs in one tensor.

The loss ``"reciprocal"`` is ``1 / fitness``: for the arm that is exactly eq. (20)'s error
integral, the quantity the fitness is the reciprocal of. ``"log"`` is ``-log(fitness)``, for
the arm the log of that integral: the same minimizer, with gradients that keep their size as
the error falls by orders of magnitude (Adam's second-moment average, with its memory of
about ``1 / (1 - betas[1])`` steps, otherwise keeps the early, large gradients and shrinks
the steps). ``"negative"`` is ``-fitness``.

Where the fitness carries no gradient (a black-box plant: the rollout ran without autograd),
``missing_gradient="raise"`` (the default) raises ``NoGradientError``; ``"skip"`` warns and
leaves the population unchanged, so a run completes and shows that BP made no progress.
An individual whose loss or gradient is not finite (a diverged rollout) gets no update that
step; ``BackpropStats.n_dropped`` counts them.
"""
import warnings
from dataclasses import dataclass

import torch

from neuroevo.genomes import check_bounds
from neuroevo.optim.base import (GenerationStats, PopulationOptimizer, check_finite_tensor,
                                 check_positive, check_range)

LOSSES = {
    "reciprocal": lambda fitness: 1 / fitness,  # the arm: eq. (20)'s error integral itself
    "log": lambda fitness: -torch.log(fitness),  # the arm: the log of that integral
    "negative": lambda fitness: -fitness,
}
MISSING_GRADIENT = ("raise", "skip")
ADAM_SETTINGS = ("lr", "betas", "eps")  # what each step takes from param_groups
ADAM_STATE = ("step", "exp_avg", "exp_avg_sq")  # Adam's state of one tensor


class NoGradientError(RuntimeError):
    """The fitness has no gradient with respect to the population."""


@dataclass(frozen=True)
class BackpropStats(GenerationStats):
    """``GenerationStats`` of one gradient step (``n_capped`` and ``pm`` are always 0)."""

    grad_norm: float  # mean over the updated individuals of the norm of each one's gradient
    n_dropped: int  # individuals left unchanged because their loss or gradient was not finite


def _check_betas(betas, name="betas"):
    try:
        b1, b2 = betas
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers in [0, 1), got {betas!r}") from None
    return (check_range(f"{name}[0]", b1, 0, 1, hi_open=True),
            check_range(f"{name}[1]", b2, 0, 1, hi_open=True))


def _cloned(value):
    """``value`` (tensors in nested dicts and lists) with every tensor copied: torch's Adam
    shares its state tensors with its state dicts both ways and updates them in place."""
    if isinstance(value, torch.Tensor):
        return value.clone()
    if isinstance(value, dict):
        return {k: _cloned(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_cloned(v) for v in value]
    return value


def _same_setting(a, b):
    """Whether two plain values are the same, of the same types (``1`` is not ``True``)."""
    return type(a) is type(b) and repr(a) == repr(b)


def individual_gradients(grads, population_size, max_grad_norm=None):
    """Per-individual clean-up of the gradients ``grads`` (one tensor a population tensor),
    in place: rows that are not finite become zero, and each individual's gradient (its rows
    of every tensor together) is scaled down to norm ``max_grad_norm`` when it is longer.
    Returns the norms before clipping ``(P,)`` and the mask of the zeroed individuals."""
    flat = [g.reshape(population_size, -1) for g in grads]
    dropped = torch.zeros(population_size, dtype=torch.bool, device=flat[0].device)
    for f in flat:
        dropped |= ~torch.isfinite(f).all(dim=1)
    for f in flat:
        f[dropped] = 0
    norms = torch.sqrt(sum(f.double().square().sum(dim=1) for f in flat))
    if max_grad_norm is not None:
        scale = (max_grad_norm / norms.clamp_min(1e-300)).clamp(max=1.0)
        for f in flat:
            f.mul_(scale.to(f.dtype).unsqueeze(1))
    return norms, dropped


class BackpropOptimizer(PopulationOptimizer):
    """Gradient descent (Adam) on a differentiable fitness, shaped like the genetic optimizers.

    Each ``step(closure)``: makes the population tensors require grad, calls ``closure()`` for
    the ``(P,)`` fitness of the current population, forms ``loss(fitness)`` per individual
    and backpropagates their sum, zeroes the gradient of individuals whose loss or gradient
    is not finite, clips each individual's gradient to ``max_grad_norm`` when given, takes
    one Adam step in place and clamps to ``bounds``. The returned stats, like the genetic
    optimizers', describe the population that was evaluated, and ``best_string`` is its
    fittest individual (before the update). The method is deterministic: ``generator`` is
    accepted for the run loop's sake and not used. Adam itself is torch's
    (``torch.optim.Adam`` over the same tensors): its moments and step counts are this
    optimizer's algorithm state, and it takes ``lr``, ``betas`` and ``eps`` from
    ``param_groups`` at every step (so a learning-rate scheduler on this optimizer works).

    Args:
        params: a population tensor ``(P, ...)`` or an iterable of them sharing P (floating).
        lr: Adam's learning rate, > 0.
        betas: Adam's moment decay rates, each in [0, 1).
        eps: Adam's denominator guard, > 0.
        loss: ``"reciprocal"`` (``1 / fitness``; the arm's eq. (20) error integral),
            ``"log"`` (``-log(fitness)``; the log of that integral) or ``"negative"``
            (``-fitness``).
        max_grad_norm: clip each individual's gradient to this norm, > 0, or None (no clip).
        bounds: ``(lo, hi)`` to clamp the weights to after each step, or None.
        missing_gradient: ``"raise"`` (``NoGradientError`` when the fitness has no gradient)
            or ``"skip"`` (a warning, and the population stays as it is).
        generator: unused (the method draws no random numbers).
    """

    nonnegative_fitness = False  # the loss takes any finite fitness (the arm's is > 0 anyway)
    accepts_fitness_values = False  # the gradient flows through its closure
    takes_gradient = True

    def __init__(self, params, *, lr=0.01, betas=(0.9, 0.999), eps=1e-8, loss="reciprocal",
                 max_grad_norm=None, bounds=None, missing_gradient="raise", generator=None):
        defaults = dict(lr=lr, betas=betas, eps=eps, loss=loss, max_grad_norm=max_grad_norm,
                        bounds=bounds, missing_gradient=missing_gradient)
        super().__init__(params, defaults, generator)
        self.adam = torch.optim.Adam([{"params": g["params"], **self._adam_settings(g)}
                                      for g in self.param_groups])

    @staticmethod
    def _adam_settings(group):
        return {key: group[key] for key in ADAM_SETTINGS}

    @staticmethod
    def _check_adam_settings(group, prefix=""):
        group["lr"] = check_positive(f"{prefix}lr", group["lr"])
        group["betas"] = _check_betas(group["betas"], f"{prefix}betas")
        group["eps"] = check_positive(f"{prefix}eps", group["eps"])

    def check_group(self, group):
        self._check_adam_settings(group)
        if group["loss"] not in LOSSES:
            raise ValueError(f"loss must be one of {sorted(LOSSES)}, got {group['loss']!r}")
        if group["max_grad_norm"] is not None:
            group["max_grad_norm"] = check_positive("max_grad_norm", group["max_grad_norm"])
        if group["missing_gradient"] not in MISSING_GRADIENT:
            raise ValueError(f"missing_gradient must be one of {MISSING_GRADIENT}, "
                             f"got {group['missing_gradient']!r}")
        if group["bounds"] is not None:
            group["bounds"] = check_bounds(group["bounds"])
            lo, hi = group["bounds"]
            if any(bool(((p < lo) | (p > hi)).any()) for p in group["params"]):
                raise ValueError(f"the population lies outside bounds {(lo, hi)}")

    def loss_gradients(self, closure):
        """The checked, detached fitness from ``closure()`` (called with autograd on) and the
        gradient of the summed loss with respect to each population tensor, as the next
        ``step`` uses them before its per-individual clean-up; None for the gradients when the
        fitness has none and ``missing_gradient="skip"`` (``NoGradientError`` with ``"raise"``)."""
        params = self.tensors()
        was = [p.requires_grad for p in params]
        with torch.enable_grad():
            for p in params:
                p.requires_grad_(True)
            try:
                fitness = closure()
                values = self._fitness(fitness)
                grads = None
                if fitness.requires_grad:
                    per_individual = LOSSES[self.param_groups[0]["loss"]](fitness.to(torch.float64))
                    finite = torch.isfinite(per_individual)
                    total = torch.where(finite, per_individual, torch.zeros_like(per_individual)).sum()
                    grads = torch.autograd.grad(total, params, allow_unused=True)
                    if all(g is None for g in grads):
                        grads = None
            finally:
                for p, flag in zip(params, was):
                    p.requires_grad_(flag)
        if grads is None:
            self._no_gradient()
            return values, None
        # copies: autograd may hand out an expanded tensor (the gradient of a sum), whose entries
        # share memory, and the clean-up writes the gradients in place
        return values, [torch.zeros_like(p) if g is None else g.clone(memory_format=torch.contiguous_format)
                        for p, g in zip(params, grads)]

    def _no_gradient(self):
        message = ("the fitness has no gradient with respect to the population: the rollout ran "
                   "without autograd (a black-box plant), so backpropagation cannot train it")
        if self.param_groups[0]["missing_gradient"] == "raise":
            raise NoGradientError(message + "; set missing_gradient='skip' to run on without updates")
        warnings.warn(message + "; the population is left unchanged", RuntimeWarning, stacklevel=5)  # the run loop

    def step(self, closure):
        """One gradient step; ``closure()`` must recompute the ``(P,)`` fitness of the
        population tensors as they are (the gradient flows through it)."""
        if not callable(closure):
            raise TypeError("BackpropOptimizer.step needs a closure that recomputes the fitness "
                            f"(a tensor of values has no gradient), got {type(closure).__name__}")
        fitness, grads = self.loss_gradients(closure)
        best_index, best_changed = self._track_best(fitness)
        grad_norm, n_dropped = 0.0, 0
        if grads is not None:
            norms, dropped = individual_gradients(grads, self.population_size,
                                                  self.param_groups[0]["max_grad_norm"])
            n_dropped = int(dropped.sum())
            grad_norm = float(norms[~dropped].mean()) if n_dropped < self.population_size else 0.0
            for p, g in zip(self.tensors(), grads):
                p.grad = g.to(p.dtype)
            for group, adam_group in zip(self.param_groups, self.adam.param_groups):
                adam_group.update(self._adam_settings(group))
            self.adam.step()
            with torch.no_grad():
                for group in self.param_groups:
                    for p in group["params"]:
                        p.grad = None
                        if group["bounds"] is not None:
                            p.clamp_(*group["bounds"])
        stats = BackpropStats(self.generation, float(fitness.max()), float(fitness.mean()), 0, 0.0,
                              best_changed, best_index, grad_norm, n_dropped)
        self.generation += 1
        return stats

    def _algorithm_state(self):
        return {"adam": _cloned(self.adam.state_dict())}

    def _check_algorithm_state(self, state):
        adam, own = state["adam"], self.adam.state_dict()
        if not isinstance(adam, dict) or adam.keys() != own.keys():
            raise ValueError(f"adam must be a torch.optim.Adam state dict, with the keys {sorted(own)}")
        self._check_adam_groups(adam["param_groups"], own["param_groups"])
        self._check_adam_moments(adam["state"])

    def _check_adam_groups(self, groups, own):
        """Adam's settings are this optimizer's: those ``step`` takes from ``param_groups`` in
        their domain, the others (weight decay, amsgrad, ...) as this optimizer sets them."""
        if not isinstance(groups, list) or len(groups) != len(own):
            raise ValueError(f"adam['param_groups'] must be a list of {len(own)} param groups")
        for i, (group, mine) in enumerate(zip(groups, own)):
            if not isinstance(group, dict) or group.keys() != mine.keys():
                raise ValueError(f"adam['param_groups'][{i}] must have the keys {sorted(mine)}")
            self._check_adam_settings(dict(group), f"adam['param_groups'][{i}]: ")
            fixed = [k for k in mine if k not in ADAM_SETTINGS and not _same_setting(group[k], mine[k])]
            if fixed:
                raise ValueError(f"adam['param_groups'][{i}] must keep this optimizer's {fixed}")

    def _check_adam_moments(self, moments):
        """Each population tensor's Adam state, where it has one: a whole step count >= 0 and
        finite moments of its shape, the second >= 0 (Adam divides by its square root)."""
        params = self.tensors()
        if not isinstance(moments, dict) or not set(moments) <= set(range(len(params))):
            raise ValueError(f"adam['state'] must map population tensor indices 0..{len(params) - 1} "
                             f"to their Adam state")
        for index, entry in moments.items():
            name = f"adam['state'][{index}]"
            if not isinstance(entry, dict) or entry.keys() != set(ADAM_STATE):
                raise ValueError(f"{name} must have the keys {list(ADAM_STATE)}")
            check_finite_tensor(f"{name}['step']", entry["step"], ())
            step = float(entry["step"])
            if step < 0 or not step.is_integer():
                raise ValueError(f"{name}['step'] must count steps, a whole number >= 0, got {step}")
            for key in ("exp_avg", "exp_avg_sq"):
                check_finite_tensor(f"{name}[{key!r}]", entry[key], params[index].shape)
            if bool((entry["exp_avg_sq"] < 0).any()):
                raise ValueError(f"{name}['exp_avg_sq'] must be >= 0: Adam divides by its square root")

    def _load_algorithm_state(self, state):
        self.adam.load_state_dict(_cloned(state["adam"]))
