"""Draw posed point sets (e.g. reconstructed shapes) on an image."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.pose import ObjectPose

__all__ = ["draw_model_points"]

_PALETTE = np.array([(255, 80, 80), (80, 200, 80), (80, 140, 255), (255, 200, 40),
                     (220, 80, 220), (40, 220, 220), (255, 140, 0), (160, 160, 255)], np.uint8)


def draw_model_points(color: np.ndarray, intrinsics: CameraIntrinsics,
                      poses: Sequence[ObjectPose], models: Sequence[np.ndarray | None]) -> np.ndarray:
    """``(H, W, 3)`` uint8: a dimmed grey ``color`` with each canonical point set ``(M, 3)``
    placed by its pose and drawn as dots, far points first (a painter's z-order)."""
    grey = color.mean(-1, keepdims=True).repeat(3, -1) * 0.5
    img = grey.astype(np.uint8)
    H, W = img.shape[:2]
    for k, (pose, pts) in enumerate(zip(poses, models)):
        if not pose.ok or pts is None or len(pts) == 0:
            continue
        cam = pose.nocs_to_cam(np.asarray(pts, dtype=np.float64))
        cam = cam[cam[:, 2] > 1e-3]
        cam = cam[np.argsort(-cam[:, 2])]
        uv = np.round(intrinsics.project(cam)).astype(int)
        shade = np.clip(1.3 - (cam[:, 2] - cam[:, 2].min()) / max(np.ptp(cam[:, 2]), 1e-6), 0.5, 1)
        col = (_PALETTE[k % len(_PALETTE)][None] * shade[:, None]).astype(np.uint8)
        for du in (0, 1):
            for dv in (0, 1):
                u, v = uv[:, 0] + du, uv[:, 1] + dv
                ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
                img[v[ok], u[ok]] = col[ok]
    return img
