"""Point sampling (numpy reference; the network has a batched torch version)."""

from __future__ import annotations

import numpy as np

from priorpose.checks import check_shape

__all__ = ["farthest_point_sampling"]


def farthest_point_sampling(points: np.ndarray, k: int, seed: int | None = 0) -> np.ndarray:
    """Indices ``(k,)`` of a farthest-point subset of ``points`` ``(N, 3)``.

    Starts from index 0 when ``seed`` is None, else from a seeded random index. ``k`` must not
    exceed N.
    """
    pts = np.asarray(points, dtype=np.float64)
    check_shape(pts, "N 3", name="points")
    n = len(pts)
    if not 0 < k <= n:
        raise ValueError(f"k must be in [1, {n}], got {k}")
    start = 0 if seed is None else int(np.random.default_rng(seed).integers(n))
    idx = np.empty(k, dtype=np.int64)
    idx[0] = start
    d = np.sum((pts - pts[start]) ** 2, axis=1)
    for i in range(1, k):
        idx[i] = int(np.argmax(d))
        d = np.minimum(d, np.sum((pts - pts[idx[i]]) ** 2, axis=1))
    return idx
