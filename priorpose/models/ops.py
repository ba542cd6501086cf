"""Batched point-cloud operations in pure torch (no compiled kernels), each with a slow reference.

Every fast op works on a batch of ``B`` clouds of equal size and vectorizes over the batch and
the points; the only Python loop is the ``k`` iterations of farthest point sampling. The
``*_reference`` functions loop over batch items and points and exist to test the fast ones.

Convention: clouds are ``(B, N, 3)`` float tensors in any consistent unit; indices are int64
and index the second dimension of the cloud they refer to. Distances are Euclidean; ``dist2``
outputs are squared distances.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from priorpose.errors import InvalidInputError, ShapeError
from priorpose.geometry.sampling import farthest_point_sampling as _fps_numpy

__all__ = [
    "square_distance",
    "farthest_point_sampling",
    "knn",
    "ball_query",
    "gather_points",
    "three_nn_interpolate",
    "farthest_point_sampling_reference",
    "knn_reference",
    "ball_query_reference",
    "gather_points_reference",
    "three_nn_interpolate_reference",
]


def _check_cloud(x: torch.Tensor, name: str) -> None:
    if x.ndim != 3 or x.shape[-1] != 3:
        raise ShapeError(f"{name} must have shape (B, N, 3), got {tuple(x.shape)}")


def square_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(B, N, M)`` squared distances between ``a`` ``(B, N, 3)`` and ``b`` ``(B, M, 3)``.

    Uses ``|a|^2 + |b|^2 - 2 a.b`` (clamped at 0): memory ``O(B N M)``, never ``(B, N, M, 3)``.
    One fused ``baddbmm`` (the norms' sum plus ``-2 a b^T``; scaling by -2 is exact, so the
    values are those of the three separate steps; as fast idle, 6x faster for 4 x 512 x 128
    beside a busy core, where the broadcast form slowed down).

    >>> square_distance(torch.zeros(1, 1, 3), torch.ones(1, 2, 3)).tolist()
    [[[3.0, 3.0]]]
    """
    norms = (a * a).sum(-1, keepdim=True) + (b * b).sum(-1).unsqueeze(-2)
    return torch.baddbmm(norms, a, b.transpose(1, 2), alpha=-2.0).clamp_min_(0.0)


#: :func:`farthest_point_sampling` excluded from ``torch.compile`` (a k-step loop the compiler
#: would unroll, costing only compile time); made by :func:`exclude_from_compile`, not at
#: import, because ``torch.compiler.disable`` imports the compiler (seconds at every start).
_fps_eager: Any = None


def exclude_from_compile() -> None:
    """Keep the farthest-point sampling eager inside ``torch.compile``'d models; call it before
    compiling (the trainer does, for ``train.compile``)."""
    global _fps_eager
    if _fps_eager is None:
        _fps_eager = torch.compiler.disable(_farthest_point_sampling)


def farthest_point_sampling(points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``(B, k)`` of a farthest-point subset of each cloud ``(B, N, 3)``.

    Starts at index 0 of every cloud (deterministic, like the numpy version with ``seed=None``);
    then repeatedly takes the point farthest from the chosen set (first index on ties).

    >>> farthest_point_sampling(torch.tensor([[[0., 0, 0], [1, 0, 0], [5, 0, 0]]]), 2).tolist()
    [[0, 2]]
    """
    if _fps_eager is not None and torch.compiler.is_compiling():
        return _fps_eager(points, k)
    return _farthest_point_sampling(points, k)


def _farthest_point_sampling(points: torch.Tensor, k: int) -> torch.Tensor:
    _check_cloud(points, "points")
    B, N, _ = points.shape
    if not 0 < k <= N:
        raise InvalidInputError(f"k must be in [1, {N}], got {k}")
    pts = points.detach()
    if pts.device.type == "cpu" and pts.dtype in (torch.float32, torch.float64) and not (
            torch.jit.is_tracing() or torch.jit.is_scripting()):
        return _fps_cpu(pts, k)
    return _fps_torch(pts, k)


def _fps_torch(pts: torch.Tensor, k: int) -> torch.Tensor:
    """:func:`farthest_point_sampling` in torch ops (any device; the CPU path's reference)."""
    B = pts.shape[0]
    idx = torch.zeros(B, k, dtype=torch.long, device=pts.device)
    ar = torch.arange(B, device=pts.device)
    d = ((pts - pts[:, :1]) ** 2).sum(-1)
    for i in range(1, k):
        nxt = d.argmax(-1)
        idx[:, i] = nxt
        d = torch.minimum(d, ((pts - pts[ar, nxt].unsqueeze(1)) ** 2).sum(-1))
    return idx


def _fps_cpu(pts: torch.Tensor, k: int) -> torch.Tensor:
    """:func:`farthest_point_sampling` of CPU clouds ``(B, N, 3)`` in numpy, in the same
    arithmetic (same dtype, ``(dx^2 + dy^2) + dz^2``, first index on ties), so the same
    indices: a k-step loop costs a few microseconds per numpy call against tens per torch
    call (4-5x faster for 3 clouds of 512 points, k 128)."""
    p = np.ascontiguousarray(pts.numpy().transpose(0, 2, 1))  # (B, 3, N)
    B = p.shape[0]
    idx = np.zeros((B, k), dtype=np.int64)
    ar = np.arange(B)
    t = np.empty_like(p)
    np.square(np.subtract(p, p[:, :, :1], out=t), out=t)
    d = t.sum(1)
    for i in range(1, k):
        j = d.argmax(1)
        idx[:, i] = j
        np.square(np.subtract(p, p[ar, :, j][:, :, None], out=t), out=t)
        np.minimum(d, t.sum(1), out=d)
    return torch.from_numpy(idx)


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest ``ref`` points of every query point.

    Args:
        query: ``(B, S, 3)`` query points.
        ref: ``(B, N, 3)`` reference points, ``k <= N``.

    Returns:
        ``dist2`` ``(B, S, k)`` squared distances, ascending, and ``idx`` ``(B, S, k)`` into
        ``ref``. The neighbours are chosen on the fast expanded-form distances; the returned
        distances are recomputed from the points (exact to float rounding).
    """
    _check_cloud(query, "query")
    _check_cloud(ref, "ref")
    if not 0 < k <= ref.shape[1]:
        raise InvalidInputError(f"k must be in [1, {ref.shape[1]}], got {k}")
    d = square_distance(query, ref)
    _, idx = torch.topk(d, k, dim=-1, largest=False, sorted=True)
    # the expanded form loses precision to cancellation (|a|^2 + |b|^2 - 2ab in float32, whose
    # rounding depends on the CPU's matmul blocking): recompute the k kept distances exactly
    dist2 = ((gather_points(ref, idx) - query.unsqueeze(2)) ** 2).sum(-1)
    dist2, order = torch.sort(dist2, dim=-1, stable=True)
    return dist2, torch.gather(idx, -1, order)


def ball_query(centres: torch.Tensor, points: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """Up to ``nsample`` neighbours within ``radius`` of each centre (PointNet++ grouping).

    Takes the neighbours with the smallest indices (as the original CUDA kernel does) and pads
    a short group by repeating its first member; a centre with no point in range gets its
    nearest point.

    Args:
        centres: ``(B, S, 3)``.
        points: ``(B, N, 3)``.

    Returns:
        ``(B, S, nsample)`` int64 indices into ``points``.
    """
    _check_cloud(centres, "centres")
    _check_cloud(points, "points")
    N = points.shape[1]
    d = square_distance(centres, points)
    m = min(nsample, N)
    # the j-th in-range point by index is where the running count of in-range points first
    # reaches j (a binary search per row: 1.4-2x faster idle than a top-k of index keys); the
    # count in int32 (exact up to 2^31 points): a bool's default int64 cumsum takes a slow
    # path, 10x slower on this project's CPU for 4 x 128 x 512
    count = (d <= radius * radius).cumsum(-1, dtype=torch.int32)
    j = torch.arange(1, m + 1, dtype=torch.int32, device=d.device)
    pos = torch.searchsorted(count, j.expand(*count.shape[:-1], m).contiguous())
    inside = pos < N
    nearest = d.argmin(-1, keepdim=True)
    first = torch.where(inside[..., :1], pos[..., :1], nearest)
    idx = torch.where(inside, pos, first.expand_as(pos))
    if m < nsample:
        idx = torch.cat([idx, first.expand(-1, -1, nsample - m)], -1)
    return idx


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` ``(B, N, C)`` at ``idx`` ``(B, *I)``: a ``(B, *I, C)`` tensor."""
    if x.ndim != 3 or idx.shape[0] != x.shape[0]:
        raise ShapeError(f"gather_points needs x (B, N, C) and idx (B, ...), got "
                         f"{tuple(x.shape)} and {tuple(idx.shape)}")
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def three_nn_interpolate(unknown: torch.Tensor, known: torch.Tensor, known_feats: torch.Tensor,
                         eps: float = 1e-8, idx: torch.Tensor | None = None) -> torch.Tensor:
    """Inverse-distance weighted interpolation from the 3 nearest known points.

    Args:
        unknown: ``(B, n, 3)`` where features are wanted.
        known: ``(B, m, 3)`` where they are known (``m >= 1``; fewer than 3 uses all of them).
        known_feats: ``(B, m, C)``.
        idx: ``(B, n, k)`` the neighbours to use, nearest first (``knn(unknown, known, k)``'s
            indices); None finds the 3 nearest.

    Returns:
        ``(B, n, C)`` with weights ``1 / (d + eps)`` normalized over the neighbours (``d`` the
        Euclidean distance).
    """
    if idx is None:
        _, idx = knn(unknown, known, min(3, known.shape[1]))
    # the distances as knn returns them (recomputed from the points, in idx's order)
    dist2 = ((gather_points(known, idx) - unknown.unsqueeze(2)) ** 2).sum(-1)
    w = 1.0 / (dist2.sqrt() + eps)
    w = w / w.sum(-1, keepdim=True)
    return (gather_points(known_feats, idx) * w.unsqueeze(-1)).sum(-2)


# ----------------------------------------------------------------------------- references


def farthest_point_sampling_reference(points: torch.Tensor, k: int) -> torch.Tensor:
    """Per-cloud loop over :func:`priorpose.geometry.farthest_point_sampling` (numpy)."""
    out = [_fps_numpy(p.detach().cpu().double().numpy(), k, seed=None) for p in points]
    return torch.as_tensor(np.stack(out), device=points.device)


def knn_reference(query: torch.Tensor, ref: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Loop version of :func:`knn` (explicit differences, stable argsort)."""
    B, S, _ = query.shape
    dist2 = torch.empty(B, S, k, dtype=query.dtype)
    idx = torch.empty(B, S, k, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            d = ((ref[b] - query[b, s]) ** 2).sum(-1)
            order = torch.argsort(d, stable=True)[:k]
            idx[b, s], dist2[b, s] = order, d[order]
    return dist2, idx


def ball_query_reference(centres: torch.Tensor, points: torch.Tensor, radius: float,
                         nsample: int) -> torch.Tensor:
    """Loop version of :func:`ball_query`."""
    B, S, _ = centres.shape
    out = torch.empty(B, S, nsample, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            d = ((points[b] - centres[b, s]) ** 2).sum(-1)
            found = [j for j in range(points.shape[1]) if d[j] <= radius * radius][:nsample]
            if not found:
                found = [int(d.argmin())]
            out[b, s] = torch.tensor(found + [found[0]] * (nsample - len(found)))
    return out


def gather_points_reference(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Loop version of :func:`gather_points`."""
    return torch.stack([x[b][idx[b]] for b in range(x.shape[0])])


def three_nn_interpolate_reference(unknown: torch.Tensor, known: torch.Tensor,
                                   known_feats: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Loop version of :func:`three_nn_interpolate`."""
    B, n, _ = unknown.shape
    out = torch.empty(B, n, known_feats.shape[-1], dtype=known_feats.dtype)
    for b in range(B):
        for i in range(n):
            d = ((known[b] - unknown[b, i]) ** 2).sum(-1).sqrt()
            order = torch.argsort(d, stable=True)[: min(3, known.shape[1])]
            w = 1.0 / (d[order] + eps)
            out[b, i] = (known_feats[b, order] * (w / w.sum())[:, None]).sum(0)
    return out
