"""Squared Chamfer distances between batched point sets (pure torch), with loop references."""

from __future__ import annotations

import torch

from priorpose.models.ops import square_distance

__all__ = ["nearest_index", "nearest_dist2", "chamfer_squared", "one_sided_chamfer",
           "chamfer_squared_reference", "one_sided_chamfer_reference"]


@torch.no_grad()
def nearest_index(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` int64: the index in ``b`` ``(B, M, 3)`` of each ``a`` ``(B, N, 3)`` point's
    nearest neighbour (no gradient).

    ``|a_i|^2`` is the same for every candidate of row ``i``, so only ``|b_j|^2 - 2 a_i.b_j`` is
    formed: one fused ``baddbmm`` and an ``argmin`` over the ``(B, N, M)`` block.
    """
    a, b = a.detach(), b.detach()
    rows = torch.baddbmm((b * b).sum(-1).unsqueeze(1), a, b.transpose(1, 2), alpha=-2.0)
    return rows.argmin(-1)


def _dist2_to(a: torch.Tensor, b: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` squared distance from ``a`` to the ``b`` points at ``idx`` (with gradient)."""
    near = torch.gather(b, 1, idx.unsqueeze(-1).expand(-1, -1, 3))
    return ((a - near) ** 2).sum(-1)


def nearest_dist2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(B, N)``: squared distance from each point of ``a`` ``(B, N, 3)`` to its nearest in
    ``b`` ``(B, M, 3)``.

    The neighbour is found without gradient and the distance recomputed from the two points,
    which gives the gradient of ``min_j |a_i - b_j|^2`` (exactly, where the nearest point is
    unique) without an autograd graph over the ``(B, N, M)`` block: about 3x cheaper to train.
    """
    return _dist2_to(a, b, nearest_index(a, b))


def chamfer_squared(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric squared Chamfer distance, averaged over the batch (a scalar).

    ``CD(a, b) = mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2`` per item, for ``a``
    ``(B, N, 3)`` and ``b`` ``(B, M, 3)`` (neighbours found as in :func:`nearest_dist2`).

    >>> chamfer_squared(torch.zeros(1, 1, 3), torch.tensor([[[0., 0, 1], [0, 0, 2]]])).item()
    3.5
    """
    with torch.no_grad():
        d = square_distance(a.detach(), b.detach())
        ia, ib = d.argmin(-1), d.argmin(-2)
        del d
    return (_dist2_to(a, b, ia).mean(-1) + _dist2_to(b, a, ib).mean(-1)).mean()


def one_sided_chamfer(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None
                      ) -> torch.Tensor:
    """``mean over kept a of min_b |a - b|^2``, averaged over items that keep any point.

    Args:
        a: ``(B, N, 3)`` points to pull towards ``b``.
        b: ``(B, M, 3)``.
        mask: ``(B, N)`` bool of the points of ``a`` to keep (None keeps all). Items with no kept
            point are left out of the batch mean; with none anywhere the result is 0 (with a
            graph, so it can be summed into a loss).
    """
    d = nearest_dist2(a, b)
    m = torch.ones_like(d, dtype=torch.bool) if mask is None else mask.bool()
    w = m.to(d.dtype)
    n = w.sum(-1)
    per_item = (d * w).sum(-1) / n.clamp_min(1)
    has = (n > 0).to(d.dtype)
    return (per_item * has).sum() / has.sum().clamp_min(1)


def chamfer_squared_reference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Loop version of :func:`chamfer_squared`."""
    total = a.new_zeros(())
    for x, y in zip(a, b):
        ab = torch.stack([((y - p) ** 2).sum(-1).min() for p in x]).mean()
        ba = torch.stack([((x - q) ** 2).sum(-1).min() for q in y]).mean()
        total = total + ab + ba
    return total / a.shape[0]


def one_sided_chamfer_reference(a: torch.Tensor, b: torch.Tensor,
                                mask: torch.Tensor | None = None) -> torch.Tensor:
    """Loop version of :func:`one_sided_chamfer`."""
    vals = []
    for i in range(a.shape[0]):
        keep = [j for j in range(a.shape[1]) if mask is None or bool(mask[i, j])]
        if keep:
            vals.append(torch.stack([((b[i] - a[i, j]) ** 2).sum(-1).min() for j in keep]).mean())
    return torch.stack(vals).mean() if vals else a.new_zeros(())
