"""Seeded procedural instances of the six NOCS categories, normalized as NOCS.

Convention: every instance mesh is in the NOCS canonical frame of its category: y up,
centred on its tight axis-aligned box, the box diagonal exactly 1; mug handles point along
+x; bottle, bowl and can are symmetric about y; laptop and camera are oriented as the NOCS
mean shapes (see the category modules).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from priorpose.errors import InvalidInputError, UnknownCategoryError
from priorpose.synth.meshes._build import normalize_nocs
from priorpose.synth.meshes._shape import BuiltShape
from priorpose.synth.meshes.bottle import build_bottle
from priorpose.synth.meshes.bowl import build_bowl
from priorpose.synth.meshes.camera import build_camera
from priorpose.synth.meshes.can import build_can
from priorpose.synth.meshes.laptop import build_laptop
from priorpose.synth.meshes.mug import build_mug

__all__ = ["CATEGORIES", "SynthInstance", "generate_instance", "sample_surface", "BUILDERS"]

#: Category name -> builder, in NOCS class order.
BUILDERS: dict[str, Callable[[np.random.Generator], BuiltShape]] = {
    "bottle": build_bottle,
    "bowl": build_bowl,
    "camera": build_camera,
    "can": build_can,
    "laptop": build_laptop,
    "mug": build_mug,
}

#: The categories the generator can build (the NOCS categories, class-id order).
CATEGORIES: tuple[str, ...] = tuple(BUILDERS)


@dataclass(frozen=True, eq=False)
class SynthInstance:
    """One object instance in its NOCS canonical frame.

    Attributes:
        category: category name.
        mesh: triangle mesh, NOCS units (tight box centred at the origin, diagonal 1).
        instance_id: ``"<category>-<seed:06d>"`` for generated instances, or the user's name.
        params: the shape parameters that made it (JSON-friendly scalars); mugs also carry
            ``handle_x_min`` (NOCS units): canonical points with larger x are the handle.
        handle_direction: ``(3,)`` unit vector of the mug handle (+x), None for other categories.
        metric_size: ``(3,)`` metric tight-box extents (m) along canonical x, y, z that scenes
            place the instance at (a user mesh of known unit,
            :func:`~priorpose.synth.load_user_mesh` ``unit=``); None: scenes draw its size from
            the category's range (:data:`~priorpose.synth.scene.METRIC_SIZE_RANGES`).
    """

    category: str
    mesh: trimesh.Trimesh
    instance_id: str
    params: dict[str, Any] = field(default_factory=dict)
    handle_direction: np.ndarray | None = None
    metric_size: np.ndarray | None = None

    @property
    def model_id(self) -> str:
        return self.instance_id


def generate_instance(category: str, seed: int) -> SynthInstance:
    """Build the instance of ``category`` defined by ``seed`` (same seed, same mesh).

    >>> inst = generate_instance("mug", 123)
    >>> inst.instance_id
    'mug-000123'
    >>> bool(abs(np.linalg.norm(inst.mesh.extents) - 1) < 1e-9)
    True
    """
    if category not in BUILDERS:
        raise UnknownCategoryError("category", category, CATEGORIES)
    if int(seed) < 0:
        raise InvalidInputError(f"seed must be non-negative, got {seed}")
    rng = np.random.default_rng([int(seed), CATEGORIES.index(category)])
    built = BUILDERS[category](rng)
    centre_x = float(built.mesh.bounds.mean(0)[0])
    mesh, factor = normalize_nocs(built.mesh)
    params = dict(built.params)
    params["nocs_factor"] = factor
    for name, x in built.x_marks.items():
        params[name] = (x - centre_x) * factor
    hd = np.array([1.0, 0.0, 0.0]) if category == "mug" else None
    return SynthInstance(category, mesh, f"{category}-{int(seed):06d}", params, hd)


def sample_surface(instance: SynthInstance, n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` float64 area-uniform samples of the instance surface, NOCS units."""
    if n <= 0:
        raise InvalidInputError(f"n must be positive, got {n}")
    pts, _ = trimesh.sample.sample_surface(instance.mesh, int(n), seed=int(seed))
    return np.asarray(pts, dtype=np.float64)
