"""Draw posed point sets (e.g. reconstructed shapes) on an image."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.pose import ObjectPose
from priorpose.viz.colors import category_color
from priorpose.viz.labels import draw_label, draw_title, font_for_height, pixel_bbox, place_labels, text_size

__all__ = ["SHAPES_TITLE", "draw_model_points"]

#: The title of ``shapes.png`` (demo): what the dots are.
SHAPES_TITLE = ("Reconstructed shapes at the estimated poses, coloured by category ('prior': "
                "the category's mean shape, where the backend reconstructs none)")


def draw_model_points(color: np.ndarray, intrinsics: CameraIntrinsics,
                      poses: Sequence[ObjectPose], models: Sequence[np.ndarray | None],
                      title: str | None = None, labels: Sequence[str] | None = None) -> np.ndarray:
    """A dimmed grey ``color`` with each canonical point set placed by its pose, as dots.

    Args:
        color: ``(H, W, 3)`` uint8 RGB.
        poses: one pose per point set (camera frame).
        models: ``(M, 3)`` NOCS points per pose (None: nothing drawn for it).
        title: a title bar above the image (the result is then taller than ``color``).
        labels: one text per pose, drawn beside its points on a dark background.

    Returns:
        ``(H', W, 3)`` uint8, ``H' = H`` without a title. Far points are drawn first (a
        painter's z-order); each object in its category's colour
        (:func:`~priorpose.viz.colors.category_color`), shaded by depth.
    """
    grey = color.mean(-1, keepdims=True).repeat(3, -1) * 0.5
    img = grey.astype(np.uint8)
    H, W = img.shape[:2]
    anchors, texts, cols = [], [], []
    for k, (pose, pts) in enumerate(zip(poses, models)):
        if not pose.ok or pts is None or len(pts) == 0:
            continue
        cam = pose.nocs_to_cam(np.asarray(pts, dtype=np.float64))
        cam = cam[cam[:, 2] > 1e-3]
        if len(cam) == 0:
            continue
        cam = cam[np.argsort(-cam[:, 2])]
        uv = np.round(intrinsics.project(cam)).astype(int)
        shade = np.clip(1.3 - (cam[:, 2] - cam[:, 2].min()) / max(np.ptp(cam[:, 2]), 1e-6), 0.5, 1)
        base = np.array(category_color(pose.category), dtype=np.float64)
        col = (base[None] * shade[:, None]).astype(np.uint8)
        for du in (0, 1):
            for dv in (0, 1):
                u, v = uv[:, 0] + du, uv[:, 1] + dv
                ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
                img[v[ok], u[ok]] = col[ok]
        if labels is not None:
            anchors.append(pixel_bbox(uv.astype(float), W, H))
            texts.append(labels[k])
            cols.append(category_color(pose.category))
    if texts:
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        font = font_for_height(H)
        line_h = text_size(font, "Ag")[1] + 6
        sizes = [(text_size(font, t)[0] + 10, line_h) for t in texts]
        for rect, text, c in zip(place_labels(anchors, sizes, W, H), texts, cols):
            draw_label(draw, rect, text, c, font)
        img = np.asarray(pil)
    return draw_title(img, title) if title else img
