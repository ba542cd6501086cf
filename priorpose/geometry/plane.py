"""RANSAC plane fitting with the caller's own random generator.

Open3D's ``PointCloud.segment_plane`` draws from one process-wide generator
(``o3d.utility.random.seed``): two threads fitting planes change each other's draws, and an
object's plane depended on the objects fitted before it in the same call. This fitter takes a
``numpy.random.Generator``, so the result depends only on the points and the seed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.errors import InvalidInputError

__all__ = ["PlaneFit", "fit_plane_ransac", "least_squares_plane", "toward_origin"]


class PlaneFit(NamedTuple):
    """A plane ``normal . p + offset = 0`` and its inliers.

    Attributes:
        normal: ``(3,)`` unit normal (the sign is not oriented; callers orient it).
        offset: ``d`` in metres, in the points' frame.
        inliers: ``(N,)`` bool, points within the threshold of the final plane.
    """

    normal: np.ndarray
    offset: float
    inliers: np.ndarray


def toward_origin(normal: np.ndarray, offset: float) -> tuple[np.ndarray, float]:
    """The plane ``normal . p + offset = 0`` with its normal oriented towards the origin (the
    camera: ``offset >= 0``, the origin on the positive side)."""
    return (-normal, -float(offset)) if offset < 0 else (normal, float(offset))


def least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """``(normal (3,), offset)``: the total-least-squares plane ``normal . p + offset = 0`` of
    ``(N, 3)`` points (the normal is their smallest principal axis, its sign not oriented)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[-1]
    return normal, -float(normal @ centre)


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float,
    iterations: int,
    rng: np.random.Generator,
    *,
    max_score_points: int = 5000,
    chunk: int = 64,
) -> PlaneFit | None:
    """The plane holding the most points within ``threshold``, refitted on its inliers.

    ``iterations`` planes through 3 random points are scored by their inlier count (ties: the
    smaller mean inlier distance) on at most ``max_score_points`` of the points (a random
    subset); the best one's inliers over all points are refitted by least squares and the
    inliers recomputed from the refit.

    Args:
        points: ``(N, 3)`` finite points (m).
        threshold: inlier distance (m), > 0.
        iterations: number of hypotheses, >= 1.
        rng: the generator of the draws (the result is a function of the points and it).

    Returns:
        A :class:`PlaneFit`, or None with fewer than 3 points or only degenerate triples.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidInputError(f"points must be (N, 3), got {pts.shape}")
    if not threshold > 0 or iterations < 1:
        raise InvalidInputError(f"need threshold > 0 and iterations >= 1, got {threshold}, "
                                f"{iterations}")
    n = len(pts)
    if n < 3:
        return None
    score_pts = pts if n <= max_score_points else pts[rng.choice(n, max_score_points,
                                                                 replace=False)]
    triples = rng.integers(0, n, size=(iterations, 3))
    a, b, c = pts[triples[:, 0]], pts[triples[:, 1]], pts[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("ij,ij->i", normals, a[good])
    counts = np.empty(len(normals), dtype=np.int64)
    errs = np.empty(len(normals))
    # one (chunk, P) buffer for every chunk: fresh temporaries of this size cost more in
    # page faults than the arithmetic; a hypothesis per row, so that the sums over the points
    # run along contiguous memory
    buf = np.empty((min(chunk, len(normals)), len(score_pts)))
    score_t = np.ascontiguousarray(score_pts.T)
    for s in range(0, len(normals), chunk):
        e = min(s + chunk, len(normals))
        dist = buf[:e - s]
        np.matmul(normals[s:e], score_t, out=dist)
        np.add(dist, offsets[s:e, None], out=dist)
        np.abs(dist, out=dist)  # (h, P) point-plane distances
        inl = dist < threshold
        c = np.count_nonzero(inl, axis=1)
        np.multiply(dist, inl, out=dist)
        counts[s:e] = c
        errs[s:e] = np.where(c > 0, dist.sum(axis=1) / np.maximum(c, 1), np.inf)
    # the most inliers, then the smallest mean inlier distance; the first such on a tie
    top = np.flatnonzero(counts == counts.max())
    best = int(top[np.argmin(errs[top])])
    inliers = np.abs(pts @ normals[best] + offsets[best]) < threshold
    if inliers.sum() < 3:
        return PlaneFit(normals[best], float(offsets[best]), inliers)
    normal, offset = least_squares_plane(pts[inliers])
    return PlaneFit(normal, offset, np.abs(pts @ normal + offset) < threshold)
