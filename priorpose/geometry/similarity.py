"""Similarity transforms and their least-squares fit (Umeyama, 1991)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["SimilarityTransform", "umeyama"]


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
