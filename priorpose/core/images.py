"""Reading image files: one reader, errors that name the file and what it should have been."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from priorpose.errors import InvalidInputError, PriorPoseError

__all__ = ["read_image", "as_rgb"]


def read_image(path: str | Path, what: str,
               error: type[PriorPoseError] = InvalidInputError) -> np.ndarray:
    """The pixels of the image file ``path`` as PIL decodes them (palette images as RGB).

    Args:
        path: the file.
        what: what the file should hold, for the message (e.g. ``"depth PNG (uint16 mm)"``).
        error: the error type raised (``DatasetError`` for dataset readers).

    Raises:
        error: the file is missing, is not an image, or is truncated or corrupt; the message
            names the file and ``what``.
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise error(f"file not found: {p} (expected the {what})")
    try:
        with Image.open(p) as im:
            if im.mode == "P":
                im = im.convert("RGB")
            return np.asarray(im)  # decodes now: a truncated file fails here, inside the try
    except UnidentifiedImageError:
        raise error(f"{p} is not an image file PIL can read; expected the {what}") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise error(f"cannot read {p} ({what}): {e}; the file may be truncated or "
                    "corrupt") from None


def as_rgb(img: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` RGB from a decoded colour image: greyscale repeated, alpha dropped (the
    dtype is kept)."""
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3])

