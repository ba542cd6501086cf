"""Per-object pose errors against ground truth (for reports; the benchmark uses priorpose.eval)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.core.pose import ObjectPose
from priorpose.geometry.rotations import geodesic_angle_deg, y_axis_angle_deg

__all__ = ["PoseError", "pose_error"]


class PoseError(NamedTuple):
    """Rotation error (deg), translation error (cm), mean relative size error (fraction)."""

    rotation_deg: float
    translation_cm: float
    size_rel: float


def pose_error(pred: ObjectPose, gt: ObjectPose, symmetric_y: bool) -> PoseError:
    """Errors of ``pred`` against ``gt``; y-axis angle only when ``symmetric_y``."""
    rot = (y_axis_angle_deg if symmetric_y else geodesic_angle_deg)(gt.rotation, pred.rotation)
    trans = float(np.linalg.norm(pred.translation - gt.translation) * 100)
    size = float(np.mean(np.abs(pred.size - gt.size) / np.maximum(gt.size, 1e-9)))
    return PoseError(rot, trans, size)
