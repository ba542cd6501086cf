"""A 2D detection: an instance mask with an optional category."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["Detection"]


@dataclass(frozen=True, eq=False)
class Detection:
    """One object instance in a frame.

    Attributes:
        mask: ``(H, W)`` bool, True on the object's pixels.
        category: category name (e.g. ``"mug"``), or None for a class-agnostic detection whose
            category a classifier stage decides.
        score: detection confidence in [0, 1].
        box: optional ``(4,)`` 2D box ``(x1, y1, x2, y2)`` in pixels; derived from the mask
            when None.
    """

    mask: np.ndarray
    category: str | None = None
    score: float = 1.0
    box: np.ndarray | None = None

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask)
        check_shape(mask, "H W", name="mask")
        if mask.dtype != np.bool_:
            if not np.isin(mask, (0, 1)).all():
                raise InvalidInputError(
                    f"mask must be boolean (or 0/1), got dtype {mask.dtype} with other values"
                )
            mask = mask.astype(bool)
        object.__setattr__(self, "mask", mask)
        if self.category is not None and not isinstance(self.category, str):
            raise InvalidInputError(f"category must be a string or None, got {self.category!r}")
        if not 0.0 <= float(self.score) <= 1.0:
            raise InvalidInputError(f"score must be in [0, 1], got {self.score}")
        object.__setattr__(self, "score", float(self.score))
        if self.box is not None:
            box = np.asarray(self.box, dtype=np.float64)
            check_shape(box, "4", name="box")
            object.__setattr__(self, "box", box)

    def bbox(self) -> np.ndarray:
        """``(4,)`` ``(x1, y1, x2, y2)`` in pixels (inclusive); the mask's box if none was given."""
        if self.box is not None:
            return self.box
        ys, xs = np.nonzero(self.mask)
        if ys.size == 0:
            return np.zeros(4)
        return np.array([xs.min(), ys.min(), xs.max(), ys.max()], dtype=np.float64)

    def with_category(self, category: str, score: float | None = None) -> Detection:
        """A copy with the category (and optionally the score) set."""
        return Detection(self.mask, category, self.score if score is None else score, self.box)
