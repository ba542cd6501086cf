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
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))  # ~6x faster than rows
    d = (x - x[start]) ** 2 + (y - y[start]) ** 2 + (z - z[start]) ** 2
    for i in range(1, k):
        j = int(np.argmax(d))
        idx[i] = j
        np.minimum(d, (x - x[j]) ** 2 + (y - y[j]) ** 2 + (z - z[j]) ** 2, out=d)
    return idx
