"""The pose error: rotation (degrees), translation (cm) and relative size error of an estimate
against the truth, the NOCS benchmark's measure, used by the evaluation, the demo, the training
metrics and the grasping trials.

Either side is an :class:`~priorpose.core.pose.ObjectPose` or a ``(4, 4)`` NOCS-to-camera
similarity ``sRT`` with the scale folded into the rotation block (results pickles, the
evaluation records), whose rotation is recovered as ``sR / cbrt(det(sR))``. Which objects are
measured by their y axis alone is :func:`priorpose.core.symmetry.is_y_symmetric`'s rule.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from priorpose.core.pose import ObjectPose

__all__ = ["PoseError", "pose_error"]

_Y = np.array([0, 1, 0])


class PoseError(NamedTuple):
    """Errors of one estimate.

    Attributes:
        rotation_deg: the geodesic angle of ``R_pred R_gt^T`` (degrees, [0, 180]), or for a
            symmetric object the angle between the two rotated y axes.
        translation_cm: ``||t_pred - t_gt||`` in centimetres.
        size_rel: mean over x, y, z of ``|s_pred - s_gt| / s_gt`` (a fraction); None when
            an ``sRT`` side comes without its extents (it holds the scale, not the box).
    """

    rotation_deg: float
    translation_cm: float
    size_rel: float | None = None


def _parts(pose: ObjectPose | np.ndarray, extents: np.ndarray | None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(R, t, metric size or None)`` of a pose or of an ``sRT`` with its NOCS extents."""
    if isinstance(pose, ObjectPose):
        return pose.rotation, pose.translation, pose.size
    m = np.asarray(pose)
    scale = np.cbrt(np.linalg.det(m[:3, :3]))
    size = None if extents is None else scale * np.asarray(extents, dtype=np.float64)
    return m[:3, :3] / scale, m[:3, 3], size


def pose_error(pred: ObjectPose | np.ndarray, gt: ObjectPose | np.ndarray, symmetric: bool,
               extents: tuple[np.ndarray, np.ndarray] | None = None) -> PoseError:
    """The errors of ``pred`` against ``gt``.

    Args:
        pred, gt: ok poses, or ``(4, 4)`` NOCS-to-camera similarities ``sRT``.
        symmetric: measure only the angle between the two NOCS y axes (bottle, bowl, can, mug
            with hidden handle: :func:`~priorpose.core.symmetry.is_y_symmetric`); otherwise
            the geodesic angle ``acos((tr(R1 R2^T) - 1) / 2)``.
        extents: for ``sRT`` sides, ``(pred, gt)`` ``(3,)`` NOCS-unit box extents (the
            results' ``scales``): the metric size is ``cbrt(det(sR)) * extents``, and
            :attr:`PoseError.size_rel` is computed; ignored for an :class:`ObjectPose` side.

    The cosine is clipped to [-1, 1] as in SPD's ``compute_RT_errors`` (the original NOCS code
    does not clip and gets NaN, which then passes every threshold, for near-perfect rotations).
    A zero-scale ``sRT`` (how failed predictions are stored) gives NaN angles.

    >>> pose_error(np.eye(4), np.eye(4), symmetric=False)
    PoseError(rotation_deg=0.0, translation_cm=0.0, size_rel=None)
    >>> p = ObjectPose("can", np.eye(3), [0.0, 0.0, 0.5], [0.06, 0.12, 0.06])
    >>> e = pose_error(p.replace(translation=np.array([0.0, 0.01, 0.5])), p, symmetric=True)
    >>> round(e.translation_cm, 6), e.size_rel
    (1.0, 0.0)
    """
    e1, e2 = (None, None) if extents is None else extents
    R1, t1, s1 = _parts(pred, e1)
    R2, t2, s2 = _parts(gt, e2)
    if symmetric:
        y1, y2 = R1 @ _Y, R2 @ _Y
        cos_theta = y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2))
    else:
        cos_theta = (np.trace(R1 @ R2.transpose()) - 1) / 2
    theta = np.arccos(np.clip(cos_theta, -1.0, 1.0)) * 180 / np.pi
    shift = np.linalg.norm(t1 - t2) * 100
    size = (None if s1 is None or s2 is None else
            float(np.mean(np.abs(s1 - s2) / np.maximum(s2, 1e-9))))
    return PoseError(float(theta), float(shift), size)
