"""Draw estimated (and optionally ground-truth) poses and grasps on an image.

Reading an overlay: each estimate is a solid box in its category's colour
(:mod:`priorpose.viz.colors`) with its canonical axes (x red, y green, z blue) and a label
``"<category> <score>"`` on a dark background; ground truth is a dashed box in the same colour.
Lines have a dark outline so that they stay visible on an object of their own colour. A legend
in the emptiest corner says so on the image itself.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.pose import ObjectPose
from priorpose.viz.colors import AXIS_COLORS, GT_DASH, category_color
from priorpose.viz.labels import (
    LABEL_BG,
    TEXT_COLOR,
    Rect,
    draw_label,
    font_for_height,
    overlap_area,
    pixel_bbox,
    place_labels,
    text_size,
)

__all__ = ["draw_poses", "draw_grasp"]

# Box edges as pairs of corner indices (corner i has sign bits (x, y, z), x slowest).
_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
          (0, 4), (1, 5), (2, 6), (3, 7)]
_OUTLINE = (20, 20, 20)


def _finite(*pts: np.ndarray) -> bool:
    return all(bool(np.all(np.isfinite(p))) for p in pts)


def _line(draw: ImageDraw.ImageDraw, a: np.ndarray, b: np.ndarray, color, width: int,
          dash: tuple[int, int] | None = None) -> None:
    """A line with a dark outline; dashed when ``dash = (on, off)`` pixels."""
    if not _finite(a, b):
        return
    segments = [(a, b)]
    if dash is not None:
        length = float(np.linalg.norm(b - a))
        step = dash[0] + dash[1]
        segments = [(a + (b - a) * s / length, a + (b - a) * min(s + dash[0], length) / length)
                    for s in np.arange(0.0, length, step)] if length > 0 else []
    for p, q in segments:
        draw.line([tuple(p), tuple(q)], fill=_OUTLINE, width=width + 2)
    for p, q in segments:
        draw.line([tuple(p), tuple(q)], fill=color, width=width)


def _legend(draw: ImageDraw.ImageDraw, rect_xy: tuple[int, int], entries: list[tuple[str, str, tuple]],
            font, line_h: int) -> Rect:
    """Draw the legend at ``rect_xy``; entries ``(kind, text, color)``, kind one of
    ``"solid"``, ``"dashed"``, ``"axes"``. Returns its rectangle."""
    w, _ = _legend_size(entries, font, line_h)
    x, y = rect_xy
    h = line_h * len(entries) + 6
    draw.rectangle([x, y, x + w - 1, y + h - 1], fill=LABEL_BG, outline=(200, 200, 200))
    for i, (kind, text, col) in enumerate(entries):
        yy = y + 3 + i * line_h + line_h // 2
        xs = x + 6
        if kind in ("solid", "dashed"):
            _line(draw, np.array([xs, yy], float), np.array([xs + 30, yy], float), col, 2,
                  GT_DASH if kind == "dashed" else None)
        else:
            for k, c in enumerate(AXIS_COLORS):
                draw.line([(xs + 11 * k, yy), (xs + 11 * k + 8, yy)], fill=c, width=3)
        draw.text((xs + 38, yy - line_h // 2 + 1), text, fill=TEXT_COLOR, font=font)
    return (x, y, x + w, y + h)


def _legend_size(entries, font, line_h: int) -> tuple[int, int]:
    w = max(text_size(font, t)[0] for _, t, _ in entries) + 50
    return w, line_h * len(entries) + 6


def _pick_corner(size: tuple[int, int], width: int, height: int, busy: Sequence[Rect]) -> tuple[int, int]:
    """The image corner (4 px margin) whose legend rectangle covers the least of ``busy``."""
    w, h = size
    m = 4
    corners = [(m, m), (width - w - m, m), (m, height - h - m), (width - w - m, height - h - m)]
    return min(corners, key=lambda c: sum(overlap_area((c[0], c[1], c[0] + w, c[1] + h), b)
                                          for b in busy))


def _projected_box(pose: ObjectPose, intrinsics: CameraIntrinsics) -> np.ndarray | None:
    c = pose.box_corners_cam()
    if not np.all(c[:, 2] > 1e-3):
        return None
    return intrinsics.project(c)


def draw_poses(
    color: np.ndarray,
    intrinsics: CameraIntrinsics,
    poses: Sequence[ObjectPose],
    gt: Sequence[ObjectPose] | None = None,
    labels: Sequence[str] | None = None,
    legend: bool = True,
) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 copy of ``color`` with each ok pose's 3D box, axes and label.

    Args:
        color: ``(H, W, 3)`` uint8 RGB image of the camera ``intrinsics``.
        poses: the estimates (camera frame); solid boxes in their category's colour, canonical
            axes half the largest extent long (x red, y green, z blue).
        gt: ground-truth poses, drawn as dashed boxes in their category's colour beneath the
            estimates.
        labels: one text per pose instead of ``"<category> <score>"``.
        legend: draw the legend (estimate / ground truth / axes; the labels name the
            categories, in their colours).

    Labels are placed so that they do not overlap each other or the legend
    (:func:`place_labels`).
    """
    img = Image.fromarray(np.ascontiguousarray(color))
    draw = ImageDraw.Draw(img)
    H, W = img.height, img.width
    font = font_for_height(H)
    line_h = text_size(font, "Ag")[1] + 6
    busy: list[Rect] = []

    for pose in gt or []:
        uv = _projected_box(pose, intrinsics) if pose.ok else None
        if uv is None:
            continue
        col = category_color(pose.category)
        for i, j in _EDGES:
            _line(draw, uv[i], uv[j], col, 2, GT_DASH)
        busy.append(pixel_bbox(uv, W, H))
    texts: list[str] = []
    anchors: list[Rect] = []
    cols: list[tuple[int, int, int]] = []
    for k, pose in enumerate(poses):
        uv = _projected_box(pose, intrinsics) if pose.ok else None
        if uv is None:
            continue
        col = category_color(pose.category)
        for i, j in _EDGES:
            _line(draw, uv[i], uv[j], col, 2)
        axes = pose.translation + (pose.rotation * (pose.size.max() / 2)).T
        if np.all(axes[:, 2] > 1e-3):
            ouv = intrinsics.project(np.vstack([pose.translation, axes]))
            for a, acol in zip(range(1, 4), AXIS_COLORS):
                _line(draw, ouv[0], ouv[a], acol, 2)
        anchors.append(pixel_bbox(uv, W, H))
        texts.append(labels[k] if labels is not None else f"{pose.category} {pose.score:.2f}")
        cols.append(col)
    busy += anchors

    avoid: list[Rect] = []
    if legend and (poses or gt):
        entries: list[tuple[str, str, tuple]] = [("solid", "estimate", (235, 235, 235))]
        if gt:
            entries.append(("dashed", "ground truth", (235, 235, 235)))
        entries.append(("axes", "axes x y z", (0, 0, 0)))
        size = _legend_size(entries, font, line_h)
        avoid.append(_legend(draw, _pick_corner(size, W, H, busy), entries, font, line_h))
    sizes = [(text_size(font, t)[0] + 10, line_h) for t in texts]
    for rect, text, col in zip(place_labels(anchors, sizes, W, H, avoid), texts, cols):
        draw_label(draw, rect, text, col, font)
    return np.asarray(img)


def draw_grasp(
    color: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_cam_from_grasp: np.ndarray,
    width: float,
    finger_depth: float = 0.036,
    label: str | None = None,
    line_color: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """``color`` ``(H, W, 3)`` uint8 with a parallel-jaw grasp drawn on it.

    Args:
        T_cam_from_grasp: ``(4, 4)`` the grasp frame in the camera frame (m): origin at the
            TCP between the finger pads, +z the approach, +y the closing axis
            (:mod:`priorpose.grasp`).
        width: the opening between the fingers (m).
        finger_depth: finger length behind the TCP (m), where the palm is.
        label: a text drawn by the palm.

    Drawn: the two fingers (from the pads at ``+-width/2`` along y back to the palm), the palm,
    an approach stem behind the palm, and the grasp frame's axes at the TCP (x red, y green,
    z blue, 3 cm).
    """
    T = np.asarray(T_cam_from_grasp, dtype=np.float64)
    img = Image.fromarray(np.ascontiguousarray(color))
    draw = ImageDraw.Draw(img)
    half = width / 2
    pts_g = np.array([
        [0, -half, 0], [0, half, 0],                        # finger pads
        [0, -half, -finger_depth], [0, half, -finger_depth],  # palm corners
        [0, 0, -finger_depth], [0, 0, -finger_depth - 0.05],  # approach stem
        [0, 0, 0], [0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.03],  # TCP axes
    ])
    pts_c = pts_g @ T[:3, :3].T + T[:3, 3]
    if not np.all(pts_c[:, 2] > 1e-3):
        return np.asarray(img)
    uv = intrinsics.project(pts_c)
    for i, j in ((0, 2), (1, 3), (2, 3), (4, 5)):
        _line(draw, uv[i], uv[j], line_color, 3)
    for k, acol in enumerate(AXIS_COLORS):
        _line(draw, uv[6], uv[7 + k], acol, 2)
    if label:
        font = font_for_height(img.height)
        w, h = text_size(font, label)
        rect = place_labels([pixel_bbox(uv[:6], img.width, img.height)], [(w + 10, h + 6)],
                            img.width, img.height)[0]
        draw_label(draw, rect, label, line_color, font)
    return np.asarray(img)
