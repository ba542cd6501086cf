"""Pose updates shared by refiners and registration-based backends (similarity algebra).

Convention: a pose maps NOCS points to the camera as ``p_cam = ||s|| R p_nocs + t``. A
similarity ``p -> a A p + b`` applied to the posed object in the camera frame gives the pose
``R' = A R``, ``t' = a A t + b``, ``s' = a s`` (the extents scale with ``a``, so ``||s'|| = a ||s||``).
"""

from __future__ import annotations

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError
from priorpose.geometry.rotations import rotation_about_axis

__all__ = ["split_similarity", "invert_similarity", "closest_rotation_about_y", "fit_similarity_about_axis"]


def split_similarity(T: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Split a ``(4, 4)`` similarity ``[[c Q, d], [0, 1]]`` into ``(Q (3, 3), c, d (3,))``.

    ``Q`` is re-projected onto SO(3) (Open3D's estimates are orthonormal only up to rounding).

    Raises:
        InvalidInputError: the 3x3 block is not a positive multiple of a rotation.
    """
    T = np.asarray(T, dtype=np.float64)
    check_shape(T, "4 4", name="T")
    M = T[:3, :3]
    det = float(np.linalg.det(M))
    if not np.isfinite(det) or det <= 0:
        raise InvalidInputError(f"not a proper similarity: det of the 3x3 block is {det}")
    c = det ** (1.0 / 3.0)
    U, _, Vt = np.linalg.svd(M / c)
    Q = U @ Vt
    if np.linalg.det(Q) < 0:  # cannot happen for det(M) > 0, kept as a guard against rounding
        U[:, -1] *= -1
        Q = U @ Vt
    return Q, c, T[:3, 3].copy()


def invert_similarity(Q: np.ndarray, c: float, d: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The inverse of ``p -> c Q p + d``: ``p -> a A p + b`` with ``A = Q^T``, ``a = 1/c``.

    >>> import numpy as np
    >>> A, a, b = invert_similarity(np.eye(3), 2.0, np.array([1.0, 0, 0]))
    >>> float(a), b.tolist()
    (0.5, [-0.5, 0.0, 0.0])
    """
    A = np.asarray(Q, dtype=np.float64).T
    a = 1.0 / float(c)
    return A, a, -a * A @ np.asarray(d, dtype=np.float64)


def closest_rotation_about_y(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """``R @ Ry(phi)`` with the angle ``phi`` that brings it closest to ``R_ref``.

    For an object symmetric about its canonical y axis every ``R @ Ry(phi)`` describes the same
    pose; this picks the representative nearest ``R_ref`` (maximum ``trace(R_ref^T R Ry)``).
    The y axis ``R[:, 1]`` is unchanged.

    >>> import numpy as np
    >>> from priorpose.geometry.rotations import rotation_about_axis
    >>> R = rotation_about_axis("y", 1.0)
    >>> bool(np.allclose(closest_rotation_about_y(R, np.eye(3)), np.eye(3)))
    True
    """
    M = np.asarray(R_ref, dtype=np.float64).T @ np.asarray(R, dtype=np.float64)
    # trace(M Ry(phi)) = cos(phi) (M00 + M22) + sin(phi) (M20 - M02) + M11
    phi = float(np.arctan2(M[2, 0] - M[0, 2], M[0, 0] + M[2, 2]))
    c, s = np.cos(phi), np.sin(phi)
    Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.asarray(R, dtype=np.float64) @ Ry


def fit_similarity_about_axis(src: np.ndarray, dst: np.ndarray, axis: np.ndarray | None,
                              with_scale: bool = True) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares ``dst ~ c Q src + d`` with ``Q`` a rotation about ``axis`` (or ``Q = I``).

    The constrained counterpart of :func:`priorpose.geometry.umeyama`: with ``axis`` ``(3,)``
    the rotation may only turn about that direction (closed form: for centred points the
    objective is ``cos(phi) sum(x_perp . y) + sin(phi) sum((u x x) . y)`` plus a constant);
    with ``axis=None`` only the scale and the translation are fitted.

    Args:
        src, dst: ``(N, 3)`` corresponding points, N >= 3.
        axis: ``(3,)`` rotation axis (any length), or None for no rotation.
        with_scale: fit ``c``, else ``c = 1``.

    Returns:
        ``(Q (3, 3), c, d (3,))``, the same split as :func:`split_similarity`.

    >>> import numpy as np
    >>> from priorpose.geometry.rotations import rotation_about_axis
    >>> x = np.random.default_rng(0).normal(size=(20, 3))
    >>> Q, c, d = fit_similarity_about_axis(x, 2 * x @ rotation_about_axis("y", 0.3).T + 1, [0, 1, 0])
    >>> bool(np.allclose(Q, rotation_about_axis("y", 0.3))), round(c, 6), d.round(6).tolist()
    (True, 2.0, [1.0, 1.0, 1.0])
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    dims: dict[str, int] = {}
    check_shape(src, "N 3", name="src", dims=dims)
    check_shape(dst, "N 3", name="dst", dims=dims)
    if len(src) < 3:
        raise InvalidInputError(f"fit_similarity_about_axis needs at least 3 points, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    Q = np.eye(3)
    if axis is not None:
        u = np.asarray(axis, dtype=np.float64)
        u = u / np.linalg.norm(u)
        perp = xs - np.outer(xs @ u, u)
        phi = float(np.arctan2(np.sum(np.cross(u, xs) * xd), np.sum(perp * xd)))
        Q = rotation_about_axis(u, phi)
    var_s = float(np.sum(xs**2))
    c = float(np.sum((xs @ Q.T) * xd) / var_s) if with_scale and var_s > 0 else 1.0
    if not c > 0:
        raise InvalidInputError(f"fit_similarity_about_axis found a non-positive scale {c}")
    return Q, c, mu_d - c * Q @ mu_s
