"""The simple GA's genetic operators (paper section 2), as plain functions on population tensors.

A genome may be split over several tensors (the parameters of a network); each function takes
the pieces as a list of ``(n, D_j)`` tensors whose genes, laid end to end, form the string.
All randomness comes from the ``torch.Generator`` passed in.
"""
import torch


def roulette_select(fitness, n, generator):
    """``n`` parent indices drawn with replacement, individual ``i`` with probability
    ``fitness[i] / fitness.sum()`` ("reproduction probability proportional to the fitness").

    Fitness must be finite and non-negative; an all-zero population is selected uniformly.
    """
    weights = torch.where(fitness.sum() > 0, fitness, torch.ones_like(fitness))
    return torch.multinomial(weights, n, replacement=True, generator=generator)


def one_point_crossover(first, second, pc, generator):
    """Cross pair ``j`` (``first[.][j]`` with ``second[.][j]``) with probability ``pc``.

    A crossing pair exchanges its tails at a site ``c`` drawn uniformly from ``1 .. D - 1``
    (``D`` genes in all): genes ``c .. D - 1`` swap, genes ``0 .. c - 1`` stay. Returns the two
    lists of children pieces.
    """
    n_pairs = first[0].shape[0]
    n_genes = sum(piece.shape[1] for piece in first)
    device = first[0].device
    crosses = torch.rand(n_pairs, generator=generator, device=device) < pc
    sites = torch.randint(1, max(n_genes, 2), (n_pairs,), generator=generator, device=device)
    # A pair that does not cross (or a one-gene string) gets the site D: an empty tail.
    sites = torch.where(crosses & (n_genes > 1), sites, n_genes)
    children_a, children_b, offset = [], [], 0
    for a, b in zip(first, second):
        gene_index = torch.arange(offset, offset + a.shape[1], device=device)
        tail = gene_index >= sites[:, None]
        children_a.append(torch.where(tail, b, a))
        children_b.append(torch.where(tail, a, b))
        offset += a.shape[1]
    return children_a, children_b


def reproduce(pieces, fitness, n_children, pc, generator):
    """Roulette selection then one-point crossover of consecutive parents: ``n_children`` strings.

    Parents are drawn in ``ceil(n_children / 2)`` pairs; the second child of the last pair is
    dropped when ``n_children`` is odd.
    """
    n_pairs = (n_children + 1) // 2
    parents = roulette_select(fitness, 2 * n_pairs, generator)
    first, second = parents[0::2], parents[1::2]
    children_a, children_b = one_point_crossover(
        [p[first] for p in pieces], [p[second] for p in pieces], pc, generator)
    return [torch.stack((a, b), dim=1).flatten(0, 1)[:n_children]
            for a, b in zip(children_a, children_b)]


def mutation_mask(n, n_genes, pm, per_string, generator, device=None):
    """Which genes of ``n`` strings of ``n_genes`` genes mutate: a ``(n, n_genes)`` bool mask.

    Per gene (``per_string=False``, the textbook simple GA): every gene independently with
    probability ``pm``. Per string (``per_string=True``): each string with probability ``pm``,
    at one gene drawn uniformly. The paper's settings only make sense per string: with
    ``pm0 = 1.0`` (section 4.1) a per-bit rate would complement every string.
    """
    if not per_string:
        return torch.rand(n, n_genes, generator=generator, device=device) < pm
    hit = torch.rand(n, generator=generator, device=device) < pm
    site = torch.randint(0, n_genes, (n, 1), generator=generator, device=device)
    return hit[:, None] & (torch.arange(n_genes, device=device) == site)


def mutate(genes, hit, generator, *, scale=None, bounds=None):
    """Mutate the genes where the bool mask ``hit`` is true.

    A binary gene (``bool`` or 0/1 integers) flips. A real gene gets a uniform random number in
    ``[-scale, scale]`` added (the paper's "adding a small random number", section 3) and the
    result is clamped to ``bounds = (lo, hi)`` when given.
    """
    if not genes.is_floating_point():
        return genes ^ hit.to(genes.dtype)
    noise = scale * (2 * torch.rand(genes.shape, generator=generator, dtype=genes.dtype,
                                    device=genes.device) - 1)
    mutated = torch.where(hit, genes + noise, genes)
    return mutated if bounds is None else mutated.clamp(*bounds)
