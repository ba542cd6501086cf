"""The colours and line styles of every picture: overlays, shape images, the 3D viewer.

One owner: an object of a category has the same colour in ``overlay.png``,
``overlay_no_masks.png``, ``shapes.png``, the grasp video and ``priorpose view``, whatever its
place in the list of detections. Estimates are drawn solid and ground truth dashed.

Category colours avoid pure red, green and blue, which are the pose axes (x, y, z).
"""

from __future__ import annotations

import zlib

__all__ = ["CATEGORY_COLORS", "AXIS_COLORS", "GT_DASH", "category_color", "hex_color"]

#: RGB of each NOCS category.
CATEGORY_COLORS: dict[str, tuple[int, int, int]] = {
    "bottle": (23, 190, 207),
    "bowl": (255, 127, 14),
    "camera": (255, 221, 51),
    "can": (227, 119, 194),
    "laptop": (160, 120, 230),
    "mug": (188, 189, 34),
}

#: RGB of the canonical x, y, z axes.
AXIS_COLORS: tuple[tuple[int, int, int], ...] = ((230, 30, 30), (30, 200, 30), (40, 90, 255))

#: Ground-truth lines in images: ``(dash, gap)`` pixels (the viewer draws them plotly "dash").
GT_DASH: tuple[int, int] = (7, 5)

# other categories: a fixed colour chosen by a hash of the name (never by list position)
_EXTRA = ((140, 86, 75), (127, 127, 127), (255, 152, 150), (152, 223, 138), (197, 176, 213),
          (219, 219, 141), (158, 218, 229), (247, 182, 210))


def category_color(category: str) -> tuple[int, int, int]:
    """The RGB colour of ``category``: fixed for NOCS categories, by a name hash otherwise.

    >>> category_color("mug")
    (188, 189, 34)
    >>> category_color("teapot") == category_color("teapot")
    True
    """
    if category in CATEGORY_COLORS:
        return CATEGORY_COLORS[category]
    return _EXTRA[zlib.crc32(category.encode()) % len(_EXTRA)]


def hex_color(rgb: tuple[int, int, int]) -> str:
    """``"#rrggbb"`` of an RGB triple.

    >>> hex_color((255, 127, 14))
    '#ff7f0e'
    """
    return "#{:02x}{:02x}{:02x}".format(*rgb)
