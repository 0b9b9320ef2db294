"""Populations of genomes and the paper's binary-to-real decoding.

A population is a tensor whose leading dimension is the population size P: floating tensors are
real genomes (the paper's neural-network weights, section 3), ``torch.bool`` tensors are binary
genomes (the paper's 37-bit strings of section 4.1).
"""
import math
from dataclasses import dataclass

import torch


def real_population(size, n_genes, bounds, *, generator=None, dtype=torch.float32, device=None):
    """``size`` real genomes of ``n_genes`` genes drawn uniformly in ``bounds = (lo, hi)``."""
    lo, hi = check_bounds(bounds)
    u = torch.rand(size, n_genes, generator=generator, dtype=dtype, device=device)
    return lo + (hi - lo) * u


def binary_population(size, n_bits, *, generator=None, device=None):
    """``size`` binary genomes of ``n_bits`` fair random bits, as a ``torch.bool`` tensor."""
    return torch.rand(size, n_bits, generator=generator, device=device) < 0.5


def check_bounds(bounds, name="bounds"):
    """``(lo, hi)`` as a tuple of floats, or ``ValueError`` naming ``name``: two finite numbers
    (not booleans) with lo < hi."""
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        lo = hi = None
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (lo, hi))
    if not (numbers and math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{name} must be a pair (lo, hi) of finite numbers with lo < hi, got {bounds!r}")
    return float(lo), float(hi)


@dataclass(frozen=True)
class BinaryField:
    """One parameter coded on ``bits`` bits (most significant first) and decoded into [lo, hi)."""

    bits: int
    lo: float
    hi: float

    def __post_init__(self):
        if not isinstance(self.bits, int) or not 1 <= self.bits <= 62:
            raise ValueError(f"BinaryField bits must be an integer in [1, 62], got {self.bits!r}")
        check_bounds((self.lo, self.hi))

    @property
    def step(self):
        """The decoding resolution ``(hi - lo) / 2**bits``."""
        return (self.hi - self.lo) / 2**self.bits


class BinaryEncoding:
    """Fixed-width fields laid end to end in a bit string (the paper's section 4.1 coding).

    Field ``j`` with integer value ``k`` (its bits read most significant first) decodes to
    ``lo + k (hi - lo) / 2**bits``. This is the decoding under which the paper's reported
    p2 = -0.375 is the representable value nearest the true -0.371 (docs/design.md, section 2.7);
    dividing by ``2**bits - 1`` would give -0.370 instead.
    """

    def __init__(self, fields):
        self.fields = tuple(fields)
        if not self.fields:
            raise ValueError("BinaryEncoding needs at least one field")
        self.n_bits = sum(f.bits for f in self.fields)

    def decode(self, bits, dtype=torch.float64):
        """Bit strings ``(..., n_bits)`` (bool or 0/1 integers) to parameters ``(..., n_fields)``."""
        if bits.shape[-1] != self.n_bits:
            raise ValueError(f"expected bit strings of length {self.n_bits}, got shape {tuple(bits.shape)}")
        values, start = [], 0
        for field in self.fields:
            chunk = bits[..., start:start + field.bits].to(torch.int64)
            weights = 2 ** torch.arange(field.bits - 1, -1, -1, device=bits.device)
            k = (chunk * weights).sum(-1)
            values.append(field.lo + k.to(dtype) * field.step)
            start += field.bits
        return torch.stack(values, dim=-1)

    def encode(self, values):
        """Parameters ``(..., n_fields)`` to the bit strings of the representable values at or below them.

        Values outside a field's range are clipped to it. ``decode(encode(v))`` is ``v`` rounded
        down to the field's resolution.
        """
        values = torch.as_tensor(values, dtype=torch.float64)
        if values.shape[-1] != len(self.fields):
            raise ValueError(f"expected {len(self.fields)} values per genome, got shape {tuple(values.shape)}")
        chunks = []
        for j, field in enumerate(self.fields):
            # The 1e-9 keeps a representable value that the division lands just below on its own step.
            k = torch.floor((values[..., j] - field.lo) / field.step + 1e-9).to(torch.int64)
            k = k.clamp(0, 2**field.bits - 1)
            shifts = torch.arange(field.bits - 1, -1, -1, device=values.device)
            chunks.append(((k.unsqueeze(-1) >> shifts) & 1).bool())
        return torch.cat(chunks, dim=-1)


def population_diversity(population):
    """How spread the population is, averaged over genes: the standard deviation across
    individuals for real genes; ``4 p (1 - p)`` for binary genes whose fraction of ones is
    ``p`` (1 for an even split, 0 once every string agrees on that bit)."""
    flat = population.reshape(population.shape[0], -1)
    if flat.is_floating_point():
        return float(flat.double().std(0).mean())  # float32 squares of big genes overflow
    p = flat.double().mean(0)
    return float((4 * p * (1 - p)).mean())
