"""Rotation and translation errors of the NOCS benchmark.

Convention: ``sRT`` ``(4, 4)`` maps NOCS coordinates to the camera frame (metres) with the
scale folded into the rotation block; the rotation is recovered as ``sR / cbrt(det(sR))``.
Errors are returned as ``(degrees, centimetres)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SYMMETRIC_CATEGORIES", "is_y_symmetric", "pose_error"]

#: Categories the benchmark treats as symmetric about their NOCS y axis in every view.
SYMMETRIC_CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "can")


def is_y_symmetric(category: str, handle_visible: object = 1) -> bool:
    """True for bottle, bowl, can, and for a mug whose handle is not visible (``== 0``)."""
    return category in SYMMETRIC_CATEGORIES or (category == "mug" and handle_visible == 0)


def pose_error(sRT_pred: np.ndarray, sRT_gt: np.ndarray, symmetric: bool) -> tuple[float, float]:
    """``(rotation error in degrees, translation error in cm)`` of a prediction.

    Args:
        sRT_pred, sRT_gt: ``(4, 4)`` NOCS-to-camera similarities.
        symmetric: measure only the angle between the two NOCS y axes (bottle, bowl, can,
            mug with hidden handle); otherwise the geodesic angle ``acos((tr(R1 R2^T)-1)/2)``.

    The cosine is clipped to [-1, 1] as in SPD's ``compute_RT_errors`` (the original NOCS code
    does not clip and gets NaN, which then passes every threshold, for near-perfect rotations).

    >>> pose_error(np.eye(4), np.eye(4), symmetric=False)
    (0.0, 0.0)
    """
    p, g = np.asarray(sRT_pred), np.asarray(sRT_gt)
    R1 = p[:3, :3] / np.cbrt(np.linalg.det(p[:3, :3]))
    R2 = g[:3, :3] / np.cbrt(np.linalg.det(g[:3, :3]))
    if symmetric:
        y = np.array([0, 1, 0])
        y1, y2 = R1 @ y, R2 @ y
        cos_theta = y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2))
    else:
        cos_theta = (np.trace(R1 @ R2.transpose()) - 1) / 2
    theta = np.arccos(np.clip(cos_theta, -1.0, 1.0)) * 180 / np.pi
    shift = np.linalg.norm(p[:3, 3] - g[:3, 3]) * 100
    return float(theta), float(shift)
