"""Perspective-n-point: the rigid pose of known 3D points from their pixels.

Convention: ``p_cam = R @ p_obj + t``; pixels ``(u, v)`` as :class:`~priorpose.core.CameraIntrinsics`
(OpenCV frame, the centre of the top-left pixel at (0, 0)); no lens distortion.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["PnPResult", "solve_pnp", "pnp_dlt"]


class PnPResult(NamedTuple):
    """``p_cam = R @ p_obj + t``; ``rms_px`` the root-mean-square reprojection error (px)."""

    R: np.ndarray
    t: np.ndarray
    rms_px: float


def _project(K: np.ndarray, R: np.ndarray, t: np.ndarray, obj: np.ndarray) -> np.ndarray:
    p = obj @ R.T + t
    return np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], 1)


def pnp_dlt(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` from the direct linear transform in normalized image coordinates.

    Needs at least 6 points not all on one plane; a starting point for :func:`solve_pnp`.
    """
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    n = len(obj)
    if n < 6:
        raise InvalidInputError(f"the DLT needs at least 6 points, got {n}")
    xn = (img[:, 0] - K[0, 2]) / K[0, 0]
    yn = (img[:, 1] - K[1, 2]) / K[1, 1]
    mu, sc = obj.mean(0), float(np.sqrt(np.mean(np.sum((obj - obj.mean(0)) ** 2, 1)))) or 1.0
    X = np.hstack([(obj - mu) / sc, np.ones((n, 1))])  # conditioned object points
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4], A[0::2, 8:12] = X, -xn[:, None] * X
    A[1::2, 4:8], A[1::2, 8:12] = X, -yn[:, None] * X
    P = np.linalg.svd(A)[2][-1].reshape(3, 4)  # = lam [R | t'] for the conditioned points
    U, S, Vt = np.linalg.svd(P[:, :3])
    R, lam = U @ Vt, float(S.mean())
    if np.linalg.det(R) < 0:  # the null vector's sign is arbitrary: lam < 0
        R, lam = -R, -lam
    t_cond = P[:, 3] / lam
    # R (p - mu) / sc + t_cond = (R p + t) / sc  ->  t = sc t_cond - R mu
    return R, sc * t_cond - R @ mu


def solve_pnp(
    object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray,
    init: tuple[np.ndarray, np.ndarray] | None = None, max_evaluations: int = 200,
) -> PnPResult:
    """The rigid pose minimizing the squared reprojection error (Levenberg-Marquardt).

    The objective of OpenCV's iterative ``solvePnP`` (which SPD uses for the REAL275 train
    labels); our own implementation with :func:`scipy.optimize.least_squares`, started from
    ``init`` or from :func:`pnp_dlt`.

    Args:
        object_points: ``(N, 3)`` points in the object frame (m).
        image_points: ``(N, 2)`` their pixels ``(u, v)``.
        K: ``(3, 3)`` intrinsic matrix.
        init: a starting ``(R, t)``, e.g. a rigid fit to depth points.

    >>> rng = np.random.default_rng(1)
    >>> obj = rng.uniform(-0.1, 0.1, (50, 3)); K = np.array([[600., 0, 320], [0, 600, 240], [0, 0, 1]])
    >>> from priorpose.geometry.rotations import rotation_about_axis
    >>> R0, t0 = rotation_about_axis("y", 0.7), np.array([0.05, -0.02, 0.9])
    >>> img = _project(K, R0, t0, obj)
    >>> fit = solve_pnp(obj, img, K)
    >>> bool(np.allclose(fit.R, R0, atol=1e-8) and np.allclose(fit.t, t0, atol=1e-8))
    True
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    dims: dict[str, int] = {}
    check_shape(obj, "N 3", name="object_points", dims=dims)
    check_shape(img, "N 2", name="image_points", dims=dims)
    K = np.asarray(K, dtype=np.float64)
    check_shape(K, "3 3", name="K")
    if len(obj) < 4:
        raise InvalidInputError(f"solve_pnp needs at least 4 points, got {len(obj)}")
    R0, t0 = init if init is not None else pnp_dlt(obj, img, K)
    x0 = np.concatenate([Rotation.from_matrix(np.asarray(R0)).as_rotvec(), np.asarray(t0, float)])

    def residual(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        return (_project(K, R, x[3:], obj) - img).reshape(-1)

    sol = least_squares(residual, x0, method="lm", max_nfev=max_evaluations, xtol=1e-12,
                        ftol=1e-12, gtol=1e-12)
    R = Rotation.from_rotvec(sol.x[:3]).as_matrix()
    rms = float(np.sqrt(np.mean(np.sum(residual(sol.x).reshape(-1, 2) ** 2, 1))))
    return PnPResult(R, sol.x[3:].copy(), rms)
