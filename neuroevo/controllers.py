"""The paper's neurocontroller evaluated for a whole population at once.

Section 4.2: a feed-forward network with an input layer (the plant's states) plus a bias node,
one hidden layer plus a bias node, and an output layer; bias nodes are set to 1.0; every node
uses the bipolar sigmoid of eq. (15); the output is scaled to the actuator's range (+-10 N for
the cart-poles). The weights of individual ``i`` are row ``i`` of a ``(P, n_weights)`` genome,
so a population is one tensor that the optimizers update in place.
"""
import torch


def bipolar_sigmoid(x):
    """Eq. (15): ``f(x) = -1 + 2 / (1 + exp(-x))``, computed as the identical ``tanh(x / 2)``."""
    return torch.tanh(0.5 * x)


class BatchedMLP:
    """``n_inputs`` (+ bias) -> ``n_hidden`` (+ bias) -> ``n_outputs`` network, batched over P.

    The genome of one individual is the input-to-hidden matrix ``(n_inputs + 1, n_hidden)``
    followed by the hidden-to-output matrix ``(n_hidden + 1, n_outputs)``, each flattened row
    major; the last row of each matrix holds the bias node's weights. The output is
    ``output_scale * f(.)``, so it varies continuously in ``[-output_scale, output_scale]``.
    ``n_hidden = 0`` is the network without a hidden layer that the neuroevolution literature
    uses on the cart-poles: the inputs (+ bias) feed the outputs, one ``(n_inputs + 1,
    n_outputs)`` matrix.
    """

    def __init__(self, n_inputs, n_hidden, n_outputs=1, *, output_scale=1.0, bias=1.0):
        for name, value, least in (("n_inputs", n_inputs, 1), ("n_hidden", n_hidden, 0),
                                   ("n_outputs", n_outputs, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        if not output_scale > 0:
            raise ValueError(f"output_scale must be positive, got {output_scale!r}")
        self.n_inputs, self.n_hidden, self.n_outputs = n_inputs, n_hidden, n_outputs
        self.output_scale, self.bias = float(output_scale), float(bias)
        self.n_hidden_weights = (n_inputs + 1) * n_hidden
        self.n_features = n_hidden or n_inputs  # what the output layer sees
        self.n_weights = self.n_hidden_weights + (self.n_features + 1) * n_outputs

    def unflatten(self, genome):
        """Split ``(P, n_weights)`` genomes into ``(P, n_inputs + 1, n_hidden)`` and
        ``(P, n_features + 1, n_outputs)`` weight matrices (views, no copy; the first is empty
        without a hidden layer)."""
        if genome.ndim != 2 or genome.shape[1] != self.n_weights:
            raise ValueError(f"genome must have shape (P, {self.n_weights}), got {tuple(genome.shape)}")
        P = genome.shape[0]
        hidden = genome[:, :self.n_hidden_weights].view(P, self.n_inputs + 1, self.n_hidden)
        output = genome[:, self.n_hidden_weights:].view(P, self.n_features + 1, self.n_outputs)
        return hidden, output

    def __call__(self, genome, x):
        """Outputs for inputs ``x`` of shape ``(P, n_inputs)`` or ``(P, B, n_inputs)``.

        Returns ``(P, n_outputs)`` or ``(P, B, n_outputs)``: individual ``i`` sees ``x[i]``.
        """
        hidden_w, output_w = self.unflatten(genome)
        if x.shape[0] != genome.shape[0] or x.shape[-1] != self.n_inputs or x.ndim not in (2, 3):
            raise ValueError(
                f"inputs must have shape (P, n_inputs) or (P, B, n_inputs) with P = {genome.shape[0]}"
                f" and n_inputs = {self.n_inputs}, got {tuple(x.shape)}")
        x3 = x.unsqueeze(1) if x.ndim == 2 else x
        # baddbmm adds the bias node's row (weight times the node's constant value) in one kernel.
        h = x3 if self.n_hidden == 0 else bipolar_sigmoid(torch.baddbmm(
            self.bias * hidden_w[:, -1:, :], x3, hidden_w[:, :-1, :]))
        y = bipolar_sigmoid(torch.baddbmm(
            self.bias * output_w[:, -1:, :], h, output_w[:, :-1, :]))
        y = self.output_scale * y
        return y.squeeze(1) if x.ndim == 2 else y
