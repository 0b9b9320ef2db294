"""System identification, the paper's section 4.1: find the poles, zeros, gain and delay of
the ARX plant of eqs. (3)-(9) from an input/output record, with 37-bit binary strings."""
from dataclasses import dataclass

import torch

from neuroevo.recipe import SettingError, check_settings, setting
from neuroevo.genomes import BinaryEncoding, BinaryField
from neuroevo.plots import panels
from neuroevo.tasks.protocol import Task
from plants import ARXSystem
from plants.arx import PARAMETER_NAMES


@dataclass
class SystemIdentificationTask(Task):
    """Identify (p1, p2, z1, z2, b0, d) by maximizing the windowed fitness of eq. (6).

    Each of the pole pair, the zero pair (in [-1, 1]) and the gain b0 (in [0, 2]) takes
    ``bits`` bits (7 in the paper), the delay d in {0..3} 2 bits: 37 bits in all, decoded
    as ``lo + k (hi - lo) / 2**bits``. The record is ``n_samples`` samples of the input of
    eq. (9), drawn once from ``data_seed`` (the same system and record for every GA seed),
    and the true plant's output; the fitness uses the last ``window + 1`` output errors.
    """

    bits: int = setting(7, 1, 24)
    n_samples: int = setting(100, 2, 10**6)
    window: int = setting(30, 0, 10**6)  # below n_samples
    data_seed: int = setting(0, 0, 2**63 - 1)

    genome = "binary"

    def __post_init__(self):
        check_settings(self)
        if not self.window < self.n_samples:
            raise SettingError("window", f"must be below n_samples ({self.n_samples}), got {self.window}")
        self.system = ARXSystem(n_samples=self.n_samples, window=self.window)
        root, gain = BinaryField(self.bits, -1.0, 1.0), BinaryField(self.bits, 0.0, 2.0)
        self.encoding = BinaryEncoding([root] * 4 + [gain, BinaryField(2, 0.0, 4.0)])
        self.n_genes = self.encoding.n_bits
        self.u = self.system.input_signal(torch.Generator().manual_seed(self.data_seed))
        self.y = self.system.output(self.u)
        self.true_parameters = self.system.true_parameters()

    def decode(self, population):
        return self.encoding.decode(population)

    def memory_estimate(self, batch, gradient=False):
        """Estimated peak bytes of a generation's fitness of ``batch`` strings: a few float64
        rows of ``n_samples`` (the simulated output, its errors) a string."""
        return 8 * 8 * batch * self.n_samples

    def fitness(self, population):
        return self.system.fitness(self.decode(population), self.u, self.y)

    def metrics(self, genome):
        return dict(zip(PARAMETER_NAMES, self.decode(genome).tolist()))

    def figures(self, genome, history):
        generations = [h["generation"] for h in history]
        true = dict(zip(PARAMETER_NAMES, self.true_parameters.tolist()))
        rows = [(name, [("best string", [h[name] for h in history], "-"),
                        ("true", [true[name]] * len(history), "--")])
                for name in PARAMETER_NAMES]
        return {"estimates": panels(generations, rows, xlabel="generation",
                                    title="identified parameters (paper Figs. 1-3: p1, p2)")}

    def summary(self, genome):
        estimate = self.metrics(genome)
        error = {name: abs(estimate[name] - true) for name, true in
                 zip(PARAMETER_NAMES, self.true_parameters.tolist())}
        nearest = self.decode(self.encoding.encode(self.true_parameters))
        return {"estimate": estimate, "pole_error": max(error["p1"], error["p2"]),
                "max_abs_error": max(error.values()),
                # lists, so that a seed study's table does not repeat them as merits
                "true_parameters": self.true_parameters.tolist(),
                "nearest_representable": nearest.tolist()}
