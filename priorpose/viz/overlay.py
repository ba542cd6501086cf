"""Draw estimated (and optionally ground-truth) poses on an image."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.pose import ObjectPose

__all__ = ["draw_poses"]

# Box edges as pairs of corner indices (corner i has sign bits (x, y, z), x slowest).
_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
          (0, 4), (1, 5), (2, 6), (3, 7)]
_PALETTE = [(255, 80, 80), (80, 200, 80), (80, 140, 255), (255, 200, 40), (220, 80, 220),
            (40, 220, 220), (255, 140, 0), (160, 160, 255)]


def _line(draw: ImageDraw.ImageDraw, a: np.ndarray, b: np.ndarray, color, width: int) -> None:
    if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
        draw.line([tuple(a), tuple(b)], fill=color, width=width)


def draw_poses(
    color: np.ndarray,
    intrinsics: CameraIntrinsics,
    poses: Sequence[ObjectPose],
    gt: Sequence[ObjectPose] | None = None,
    labels: Sequence[str] | None = None,
) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 copy of ``color`` with each ok pose's 3D box and axes.

    Ground-truth boxes, when given, are drawn thin and white beneath the estimates. Axes:
    canonical x red, y green, z blue, half the box size long.
    """
    img = Image.fromarray(np.ascontiguousarray(color))
    draw = ImageDraw.Draw(img)

    def visible(p: np.ndarray) -> bool:
        return bool(np.all(p[:, 2] > 1e-3))

    for pose in gt or []:
        if not pose.ok:
            continue
        c = pose.box_corners_cam()
        if visible(c):
            uv = intrinsics.project(c)
            for i, j in _EDGES:
                _line(draw, uv[i], uv[j], (255, 255, 255), 1)
    for k, pose in enumerate(poses):
        if not pose.ok:
            continue
        col = _PALETTE[k % len(_PALETTE)]
        c = pose.box_corners_cam()
        if not visible(c):
            continue
        uv = intrinsics.project(c)
        for i, j in _EDGES:
            _line(draw, uv[i], uv[j], col, 2)
        axes = pose.translation + (pose.rotation * (pose.size.max() / 2)).T
        ouv = intrinsics.project(np.vstack([pose.translation, axes]))
        for a, acol in zip(range(1, 4), [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
            _line(draw, ouv[0], ouv[a], acol, 2)
        text = labels[k] if labels is not None else pose.category
        draw.text(tuple(uv.min(0)), text, fill=col)
    return np.asarray(img)
