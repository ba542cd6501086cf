"""3D box IoU of the NOCS benchmark, in its official and its geometrically exact form.

Convention: a box is given by a NOCS similarity ``sRT`` ``(4, 4)`` (NOCS ``RTs``: scale folded
into the rotation block, translation in metres, camera frame) and its NOCS-unit extents
``(3,)`` (NOCS ``scales``); its 8 corners are ``+-extents / 2`` mapped by ``sRT``, in the order
of the official ``get_3d_bbox`` (y sign slowest, then x, then z; ``+`` before ``-``).

Both variants take the axis-aligned bounds of those corners in the camera frame:

* ``"official"`` reproduces the published code, which reduces the ``(3, 8)`` corner array over
  axis 0, i.e. takes, for each corner, the max and min of its x, y, z coordinates, and then
  multiplies the 8 resulting "ranges" as if they were box sides (NOCS issue 47, SPD issue 17).
* ``"exact"`` reduces over the corners, i.e. the IoU of the camera-frame axis-aligned boxes
  that enclose the two transformed boxes (the computation the official code meant).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from priorpose.errors import InvalidInputError

__all__ = ["IOU_VARIANTS", "IouVariant", "box_corners", "box_iou", "symmetric_box_iou"]

IouVariant = Literal["official", "exact"]
IOU_VARIANTS: tuple[str, ...] = ("official", "exact")

# Sign index (0: +, 1: -) of each corner along x, y, z in the official get_3d_bbox order.
_CORNER_SIGN_INDEX = np.array(
    [[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1], [0, 1, 0], [0, 1, 1], [1, 1, 0], [1, 1, 1]]
)


def box_corners(sRT: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """``(8, 3)`` corners (camera frame, m) of the box ``+-extents/2`` mapped by ``sRT``.

    Args:
        sRT: ``(4, 4)`` NOCS-to-camera similarity; the result is divided by the homogeneous
            row, as the official ``transform_coordinates_3d`` does.
        extents: ``(3,)`` box extents in NOCS units.

    The arithmetic keeps the inputs' dtypes (float32 stays float32 where the official code's
    does), so the corners agree bit for bit with the official implementation.

    >>> box_corners(np.eye(4), np.array([2.0, 2.0, 2.0]))[0].tolist()
    [1.0, 1.0, 1.0]
    """
    ext = np.asarray(extents)
    half = ext / 2
    plus_minus = np.stack([half, -half])  # (2, 3)
    corners = plus_minus[_CORNER_SIGN_INDEX, np.arange(3)]  # (8, 3), dtype of ``half``
    homogeneous = np.vstack([corners.T, np.ones((1, 8), dtype=np.float32)])  # (4, 8)
    mapped = np.asarray(sRT) @ homogeneous
    return (mapped[:3, :] / mapped[3, :]).T


def _bounds_iou(corners_1: np.ndarray, corners_2: np.ndarray, reduce_axis: int) -> float:
    """IoU of the "boxes" spanned by min/max of the ``(8, 3)`` corners along ``reduce_axis``."""
    max_1, min_1 = corners_1.max(axis=reduce_axis), corners_1.min(axis=reduce_axis)
    max_2, min_2 = corners_2.max(axis=reduce_axis), corners_2.min(axis=reduce_axis)
    sides = np.minimum(max_1, max_2) - np.maximum(min_1, min_2)
    intersection = 0.0 if np.amin(sides) < 0 else np.prod(sides)
    with np.errstate(divide="ignore", invalid="ignore"):
        union = np.prod(max_1 - min_1) + np.prod(max_2 - min_2) - intersection
        return float(np.float64(intersection) / union)


def box_iou(
    sRT_pred: np.ndarray,
    sRT_gt: np.ndarray,
    extents_pred: np.ndarray,
    extents_gt: np.ndarray,
    iou: IouVariant = "official",
) -> float:
    """3D IoU of two boxes (no symmetry); NaN when both "volumes" are 0 (as officially).

    Args:
        sRT_pred, sRT_gt: ``(4, 4)`` NOCS-to-camera similarities.
        extents_pred, extents_gt: ``(3,)`` NOCS-unit extents.
        iou: ``"official"`` (the published quirk) or ``"exact"``; see the module docstring.

    >>> box_iou(np.eye(4), np.eye(4), np.ones(3), np.ones(3), iou="exact")
    1.0
    """
    if iou not in IOU_VARIANTS:
        raise InvalidInputError(f"iou variant {iou!r} is not valid. Valid: {list(IOU_VARIANTS)}")
    c1 = box_corners(sRT_pred, extents_pred)
    c2 = box_corners(sRT_gt, extents_gt)
    # corners are (8, 3) here; the official (3, 8) axis 0 is our axis 1
    return _bounds_iou(c1, c2, reduce_axis=1 if iou == "official" else 0)


def _y_rotation_4x4(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


def symmetric_box_iou(
    sRT_pred: np.ndarray,
    sRT_gt: np.ndarray,
    extents_pred: np.ndarray,
    extents_gt: np.ndarray,
    iou: IouVariant = "official",
    n_rotations: int = 20,
) -> float:
    """Max IoU over ``n_rotations`` rotations of the prediction about its own NOCS y axis.

    The rotations are ``2 pi i / n`` for ``i = 0 .. n-1`` (identity included), applied on the
    right (``sRT_pred @ Ry``), the running max starts at 0 and NaN values never win, all as in
    the official ``compute_3d_iou_new``.
    """
    best = 0.0
    for i in range(n_rotations):
        rotated = np.asarray(sRT_pred) @ _y_rotation_4x4(2 * math.pi * i / float(n_rotations))
        best = max(best, box_iou(rotated, sRT_gt, extents_pred, extents_gt, iou))
    return best
