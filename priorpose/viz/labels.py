"""Text on images: the font, label boxes on a dark background, their layout, title bars.

Pixel rectangles are ``(x0, y0, x1, y1)`` with ``x1``, ``y1`` exclusive.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = ["Rect", "label_font", "font_for_height", "text_size", "place_labels", "draw_label",
           "draw_title", "wrap_text", "pixel_bbox", "LABEL_BG", "TEXT_COLOR"]

Rect = tuple[int, int, int, int]
LABEL_BG = (25, 25, 25)
TEXT_COLOR = (255, 255, 255)


@lru_cache(maxsize=8)
def label_font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """DejaVu Sans (shipped with matplotlib) at ``size`` px; Pillow's default font otherwise."""
    import matplotlib

    path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    try:
        return ImageFont.truetype(str(path), size)
    except OSError:
        return ImageFont.load_default(size)


def font_for_height(height: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """The label font for an image ``height`` px tall: 1/30 of it, at least 11 px (16 at 480)."""
    return label_font(max(11, round(height / 30)))


def text_size(font, text: str) -> tuple[int, int]:
    """``(w, h)`` pixels of ``text`` in ``font``."""
    x0, y0, x1, y1 = font.getbbox(text)
    return int(x1 - min(x0, 0)), int(y1 - min(y0, 0))


def pixel_bbox(uv: np.ndarray, width: int, height: int) -> Rect:
    """The rectangle enclosing pixel points ``uv`` ``(N, 2)``, clipped to the image."""
    lo = np.clip(np.floor(uv.min(0)), 0, [width - 1, height - 1]).astype(int)
    hi = np.clip(np.ceil(uv.max(0)), 0, [width - 1, height - 1]).astype(int)
    return (int(lo[0]), int(lo[1]), int(hi[0]) + 1, int(hi[1]) + 1)


def overlap_area(a: Rect, b: Rect) -> int:
    """Pixels shared by two rectangles."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(w, 0) * max(h, 0)


def place_labels(anchors: Sequence[Rect], sizes: Sequence[tuple[int, int]], width: int,
                 height: int, avoid: Sequence[Rect] = (), gap: int = 2) -> list[Rect]:
    """Greedy label layout: one rectangle per label, in order, overlapping no earlier one.

    Args:
        anchors: ``(x0, y0, x1, y1)`` pixel box of the object each label belongs to.
        sizes: ``(w, h)`` pixels of each label.
        width, height: the image; labels stay inside it.
        avoid: rectangles no label may cover (e.g. the legend).
        gap: pixels between a label and its object or a neighbouring label.

    Each label tries, in order: above its object's box (left aligned), below it, above and
    below right aligned, inside the top-left corner, then further up and down in steps of its
    height. The first position that overlaps nothing placed so far wins; when every position
    overlaps something, the one with the least overlapping area.

    >>> place_labels([(10, 50, 60, 90), (12, 52, 60, 90)], [(40, 12), (40, 12)], 200, 200)
    [(10, 36, 50, 48), (12, 92, 52, 104)]
    """
    placed: list[Rect] = [tuple(int(v) for v in r) for r in avoid]  # type: ignore[misc]
    out: list[Rect] = []
    for (x0, y0, x1, y1), (w, h) in zip(anchors, sizes):
        x0, y0, x1, y1 = int(x0), int(y0), int(x1), int(y1)
        above, below = y0 - h - gap, y1 + gap
        cands = [(x0, above), (x0, below), (x1 - w, above), (x1 - w, below), (x0 + gap, y0 + gap)]
        for k in range(1, max(height // max(h + gap, 1), 1) + 1):
            cands += [(x0, above - k * (h + gap)), (x0, below + k * (h + gap))]
        best: Rect = (0, 0, w, h)
        best_cost: int | None = None
        for cx, cy in cands:
            cx = int(np.clip(cx, 0, max(width - w, 0)))
            cy = int(np.clip(cy, 0, max(height - h, 0)))
            r = (cx, cy, cx + w, cy + h)
            cost = sum(overlap_area(r, p) for p in placed)
            if best_cost is None or cost < best_cost:
                best, best_cost = r, cost
            if cost == 0:
                break
        out.append(best)
        placed.append(best)
    return out


def draw_label(draw: ImageDraw.ImageDraw, rect: Rect, text: str, color: tuple[int, int, int],
               font) -> None:
    """White ``text`` in ``rect`` on a dark box framed and flagged in ``color``."""
    x0, y0, x1, y1 = rect
    draw.rectangle([x0, y0, x1 - 1, y1 - 1], fill=LABEL_BG, outline=color, width=1)
    draw.rectangle([x0, y0, x0 + 3, y1 - 1], fill=color)
    draw.text((x0 + 6, y0 + 2), text, fill=TEXT_COLOR, font=font)


def wrap_text(text: str, font, width: int) -> list[str]:
    """``text`` broken into lines at most ``width`` px wide (at spaces and at ``\\n``)."""
    lines: list[str] = []
    for para in text.split("\n"):
        line = ""
        for word in para.split(" "):
            trial = f"{line} {word}" if line else word
            if line and text_size(font, trial)[0] > width:
                lines.append(line)
                line = word
            else:
                line = trial
        lines.append(line)
    return lines


def draw_title(color: np.ndarray, title: str) -> np.ndarray:
    """``color`` ``(H, W, 3)`` uint8 below a dark title bar (``title`` wrapped to the width):
    ``(H + bar, W, 3)``."""
    H, W = color.shape[:2]
    font = font_for_height(H)
    lines = wrap_text(title, font, W - 16)
    line_h = text_size(font, "Ag")[1] + 6
    bar = np.full((line_h * len(lines) + 6, W, 3), LABEL_BG, np.uint8)
    img = Image.fromarray(np.concatenate([bar, np.asarray(color, np.uint8)], axis=0))
    draw = ImageDraw.Draw(img)
    for i, line in enumerate(lines):
        draw.text((8, 4 + i * line_h), line, fill=TEXT_COLOR, font=font)
    return np.asarray(img)
