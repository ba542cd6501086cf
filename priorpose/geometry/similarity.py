"""Similarity transforms and their least-squares fit (Umeyama, 1991)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["SimilarityTransform", "umeyama", "RansacSimilarity", "ransac_umeyama"]


class SimilarityTransform(NamedTuple):
    """``dst = s * R @ src + t`` with R ``(3, 3)``, t ``(3,)``, s scalar."""

    R: np.ndarray
    t: np.ndarray
    s: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.s * np.asarray(points) @ self.R.T + self.t


def umeyama(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None,
            with_scale: bool = True) -> SimilarityTransform:
    """Least-squares similarity mapping ``src`` ``(N, 3)`` onto ``dst`` ``(N, 3)``.

    Args:
        src, dst: corresponding points.
        weights: optional ``(N,)`` non-negative weights.
        with_scale: fit the scale, else s = 1.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    dims: dict[str, int] = {}
    check_shape(src, "N 3", name="src", dims=dims)
    check_shape(dst, "N 3", name="dst", dims=dims)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    if len(src) < 3 or w.sum() <= 0:
        raise InvalidInputError("umeyama needs at least 3 points with positive total weight")
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var_s = float(w @ np.sum(xs**2, axis=1))
    s = float(np.trace(np.diag(S) @ D) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return SimilarityTransform(R, t, s)


class RansacSimilarity(NamedTuple):
    """The result of :func:`ransac_umeyama`.

    Attributes:
        transform: the similarity refitted on the inliers of the best hypothesis.
        inlier_ratio: the best hypothesis's inliers over all points, in [0, 1].
        inliers: ``(K,)`` indices of those inliers.
        iterations: hypotheses drawn before the stop.
    """

    transform: SimilarityTransform
    inlier_ratio: float
    inliers: np.ndarray
    iterations: int


def ransac_umeyama(
    src: np.ndarray,
    dst: np.ndarray,
    rng: np.random.Generator,
    max_iterations: int = 128,
    sample_size: int = 5,
    inlier_fraction: float = 0.1,
    confidence: float = 0.99,
    min_inlier_ratio: float = 0.1,
) -> RansacSimilarity | None:
    """A similarity ``dst = s R src + t`` robust to outliers: RANSAC over :func:`umeyama`.

    The rules of the NOCS ground-truth alignment (NOCS ``aligning.py``, SPD ``lib/align.py``
    ``estimateSimilarityTransform``; docs/datasets.md): hypotheses from ``sample_size``
    correspondences drawn with replacement; a point is an inlier when its residual is below
    ``s * inlier_fraction * D`` (``D`` the diameter of ``src``: twice its largest distance from
    its centroid, so the threshold follows the hypothesis's scale into ``dst`` units); stop
    after ``max_iterations`` or once ``1 - (1 - r^5)^i > confidence`` at iteration ``i``
    (0-based) for the best inlier ratio ``r``; refit on the best hypothesis's inliers.

    Args:
        src: ``(N, 3)`` source points (e.g. NOCS coordinates).
        dst: ``(N, 3)`` corresponding target points (e.g. camera-frame depth points).
        rng: draws the samples (the NOCS code uses the global numpy generator).

    Returns:
        None when the best inlier ratio is below ``min_inlier_ratio`` (NOCS: "something is
        wrong"), else the fit.

    >>> rng = np.random.default_rng(0)
    >>> src = rng.uniform(-0.5, 0.5, (200, 3)); dst = 0.3 * src + [0.1, 0.0, 0.8]
    >>> dst[:40] += rng.uniform(-1, 1, (40, 3))     # 20 % gross outliers
    >>> fit = ransac_umeyama(src, dst, rng)
    >>> round(fit.transform.s, 6), bool(fit.inlier_ratio >= 0.8)
    (0.3, True)
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    dims: dict[str, int] = {}
    check_shape(src, "N 3", name="src", dims=dims)
    check_shape(dst, "N 3", name="dst", dims=dims)
    n = len(src)
    if n < 3:
        raise InvalidInputError(f"ransac_umeyama needs at least 3 points, got {n}")
    diameter = 2.0 * float(np.max(np.linalg.norm(src - src.mean(0), axis=1)))
    threshold = inlier_fraction * diameter
    best_ratio, best = 0.0, np.arange(n)
    i = 0
    for i in range(max_iterations):
        pick = rng.integers(n, size=sample_size)
        try:
            hyp = umeyama(src[pick], dst[pick])
        except InvalidInputError:
            continue
        residual = np.linalg.norm(dst - hyp.apply(src), axis=1)
        inliers = np.nonzero(residual < hyp.s * threshold)[0]
        if len(inliers) / n > best_ratio:
            best_ratio, best = len(inliers) / n, inliers
        if 1.0 - (1.0 - best_ratio**sample_size) ** i > confidence:
            break
    if best_ratio < min_inlier_ratio or len(best) < 3:
        return None
    return RansacSimilarity(umeyama(src[best], dst[best]), best_ratio, best, i + 1)
