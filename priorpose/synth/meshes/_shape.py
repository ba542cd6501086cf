"""What a category builder returns before NOCS normalization."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import trimesh

__all__ = ["BuiltShape"]


@dataclass
class BuiltShape:
    """An un-normalized canonical shape (y up) and the parameters that made it.

    Attributes:
        mesh: the triangle mesh in builder units.
        params: the sampled shape parameters (builder units, JSON-friendly scalars).
        x_marks: named canonical x coordinates (builder units) to report in NOCS units after
            normalization, e.g. the mug's ``handle_x_min`` (where the handle region starts).
    """

    mesh: trimesh.Trimesh
    params: dict[str, Any]
    x_marks: dict[str, float] = field(default_factory=dict)
