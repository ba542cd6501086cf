"""The symmetry rule: which objects the benchmark, the demo, training and grasping treat as
symmetric about their canonical y axis.

A category's own symmetry (:class:`Symmetry`, stored with its prior) is a property of its
shape: ``continuous_y`` for bottle, bowl and can (:data:`SYMMETRIC_CATEGORIES`), none for the
others. The mug is the one per-view case: seen without its handle it cannot be told apart from
its turns about y, so the NOCS benchmark measures only the angle of its y axis then.
:func:`is_y_symmetric` is that rule for one object in one view; every pose error and training
label asks it.

    >>> is_y_symmetric("can"), is_y_symmetric("mug"), is_y_symmetric("mug", handle_visible=False)
    (True, False, True)
    >>> default_symmetry("bowl").kind, default_symmetry("mug").kind
    ('continuous_y', 'none')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["SYMMETRIC_CATEGORIES", "Symmetry", "SymmetryKind", "default_symmetry",
           "is_y_symmetric"]

#: Categories symmetric about their NOCS y axis in every view (the NOCS benchmark's list).
SYMMETRIC_CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "can")

SymmetryKind = Literal["none", "continuous_y", "discrete"]


@dataclass(frozen=True, eq=False)
class Symmetry:
    """The rotational symmetry of a category's canonical frame.

    Attributes:
        kind: ``"none"``, ``"continuous_y"`` (any rotation about the canonical y axis) or
            ``"discrete"`` (the finite group in ``rotations``).
        rotations: ``(K, 3, 3)`` for ``"discrete"``: the group elements, identity included.
    """

    kind: SymmetryKind = "none"
    rotations: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("none", "continuous_y", "discrete"):
            raise InvalidInputError(
                f"symmetry kind {self.kind!r} is not valid. Valid: "
                "['none', 'continuous_y', 'discrete']"
            )
        if self.kind == "discrete":
            if self.rotations is None:
                raise InvalidInputError("a discrete symmetry needs its rotations (K, 3, 3)")
            r = np.asarray(self.rotations, dtype=np.float64)
            check_shape(r, "K 3 3", name="symmetry rotations")
            object.__setattr__(self, "rotations", r)

    def group(self, n_continuous: int = 36) -> np.ndarray:
        """``(K, 3, 3)`` rotations of the group; continuous-y symmetry sampled ``n_continuous`` times."""
        if self.kind == "none":
            return np.eye(3)[None]
        if self.kind == "discrete":
            assert self.rotations is not None
            return self.rotations
        a = np.linspace(0, 2 * np.pi, n_continuous, endpoint=False)
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((n_continuous, 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1, -s, c
        return R


def default_symmetry(category: str) -> Symmetry:
    """The NOCS benchmark's symmetry of a category: bottle, bowl, can about y; others none.

    The mug is symmetric only when its handle is hidden; that is a per-view property
    (:func:`is_y_symmetric`), not the category's.
    """
    return Symmetry("continuous_y") if category in SYMMETRIC_CATEGORIES else Symmetry()


def is_y_symmetric(category: str, handle_visible: object = True) -> bool:
    """Whether an object's pose is measured by its y axis alone: bottle, bowl, can, and a mug
    whose handle is not visible (``handle_visible == 0``, i.e. False or 0 as labels store it).

    Args:
        category: the object's category name.
        handle_visible: the mug-handle flag of its label or rendering (read only for mugs;
            objects without one count as visible).
    """
    return category in SYMMETRIC_CATEGORIES or (category == "mug" and handle_visible == 0)
