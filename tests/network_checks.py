"""What the controller tests share: a layer's inputs written as the paper states them, the
reference that the networks' halved weights (`neuroevo.controllers.halved_layer`) must match
to the bit."""
import torch


def unhalved_layer(x, weights, bias):
    """The inputs of a layer's units, ``(P, B, n_units)``, for inputs ``x`` ``(P, B, n)`` and
    ``weights`` ``(P, n + 1, n_units)`` whose last row holds the bias node's weights (its value
    ``bias``), nothing halved: eq. (15)'s f of it is ``bipolar_sigmoid`` of this."""
    return torch.baddbmm(bias * weights[:, -1:, :], x, weights[:, :-1, :])
