"""Random table-top scenes: objects resting on a table, seen by a REAL275-like camera.

Convention: the world frame has z up and the table top at z = 0; objects stand upright
(canonical y = world z) with a random yaw. The camera is an OpenCV camera (x right, y down,
z forward); ``T_world_from_cam`` maps camera-frame points to the world. Each object's pose
follows the core convention ``p_cam = scale * R @ p_nocs + t`` with ``scale = ||size||``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from priorpose.core.camera import CameraIntrinsics
from priorpose.errors import InvalidInputError
from priorpose.geometry.rotations import rotation_about_axis
from priorpose.synth.meshes import CATEGORIES, SynthInstance, generate_instance
from priorpose.synth.meshes._build import normalize_nocs

__all__ = ["SPLITS", "METRIC_SIZE_RANGES", "SceneObject", "Scene", "sample_scene",
           "instance_seed", "look_at"]

#: Split name -> the half-open range of instance seeds it draws from (disjoint).
SPLITS: dict[str, tuple[int, int]] = {
    "train": (0, 800_000),
    "val": (800_000, 900_000),
    "test": (900_000, 1_000_000),
}

#: Category -> (canonical axis, min, max): the metric size (m) of that tight-box extent.
METRIC_SIZE_RANGES: dict[str, tuple[int, float, float]] = {
    "bottle": (1, 0.15, 0.30),  # height
    "bowl": (0, 0.12, 0.20),  # diameter
    "camera": (2, 0.10, 0.16),  # body width
    "can": (1, 0.08, 0.16),  # height
    "laptop": (2, 0.25, 0.40),  # width along the hinge
    "mug": (1, 0.08, 0.14),  # height
}

# canonical (x, y, z) -> world (x, -z, y): canonical y up becomes world z up
_R_WORLD_FROM_UPRIGHT = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object placed in a scene.

    Attributes:
        category: category name, or ``"distractor"``.
        instance: the canonical mesh (NOCS units).
        rotation: ``(3, 3)`` R, NOCS frame to camera frame.
        translation: ``(3,)`` t (m), the NOCS origin in the camera frame.
        size: ``(3,)`` metric extents (m) along canonical x, y, z.
        color: ``(3,)`` base RGB in [0, 1].
        texture: procedural texture ``{"kind": "plain"|"stripes"|"checker", "freq", "amp"}``.
        is_distractor: True for clutter that is not a NOCS category object.
    """

    category: str
    instance: SynthInstance
    rotation: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    color: np.ndarray
    texture: dict = field(default_factory=dict)
    is_distractor: bool = False

    @property
    def scale(self) -> float:
        """``||size||`` (m per NOCS unit)."""
        return float(np.linalg.norm(self.size))

    @property
    def model_id(self) -> str:
        return self.instance.instance_id

    def vertices_cam(self) -> np.ndarray:
        """``(V, 3)`` mesh vertices in the camera frame (m)."""
        return self.scale * np.asarray(self.instance.mesh.vertices) @ self.rotation.T + self.translation


@dataclass(frozen=True, eq=False)
class Scene:
    """A sampled scene.

    Attributes:
        seed: the scene seed.
        split: ``"train"``, ``"val"`` or ``"test"``.
        intrinsics: the camera.
        T_world_from_cam: ``(4, 4)`` camera pose in the world (z up, table top z = 0).
        objects: the placed objects (category objects first, then distractors).
        table_color: ``(3,)`` RGB in [0, 1]; ``table_texture`` its pattern parameters.
        light_dir_cam: ``(3,)`` unit direction towards the light, camera frame.
        ambient: ambient light fraction in [0, 1].
    """

    seed: int
    split: str
    intrinsics: CameraIntrinsics
    T_world_from_cam: np.ndarray
    objects: list[SceneObject]
    table_color: np.ndarray
    table_texture: dict
    light_dir_cam: np.ndarray
    ambient: float

    @property
    def T_cam_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_from_cam)


def instance_seed(split: str, scene_seed: int, index: int) -> int:
    """The instance seed of object ``index`` of scene ``scene_seed``, inside the split's range."""
    if split not in SPLITS:
        raise InvalidInputError(f"split {split!r} is not valid. Valid: {list(SPLITS)}")
    lo, hi = SPLITS[split]
    h = hashlib.blake2b(f"{split}/{scene_seed}/{index}".encode(), digest_size=8).digest()
    return lo + int.from_bytes(h, "little") % (hi - lo)


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """``(4, 4)`` ``T_world_from_cam`` of an OpenCV camera at ``centre`` (world, m) looking at
    ``target``, its x axis horizontal (world z up) before a ``roll`` (rad) about its optical
    axis; the camera must not look straight down or up."""
    centre = np.asarray(centre, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1) @ rotation_about_axis("z", float(roll))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre
    return T


def _camera_pose(rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    """A look-at camera: distance 0.3-1.2 m, elevation 20-70 deg, roll within +-5 deg."""
    dist = rng.uniform(0.3, 1.2)
    elev, azim = np.radians(rng.uniform(20, 70)), rng.uniform(0, 2 * np.pi)
    centre = target + dist * np.array([np.cos(elev) * np.cos(azim),
                                       np.cos(elev) * np.sin(azim), np.sin(elev)])
    return look_at(centre, target, np.radians(rng.uniform(-5, 5)))


def _random_color(rng: np.random.Generator) -> np.ndarray:
    import colorsys

    return np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.2, 0.9), rng.uniform(0.3, 0.95)))


def _random_texture(rng: np.random.Generator) -> dict:
    kind = str(rng.choice(["plain", "stripes", "checker"], p=[0.4, 0.3, 0.3]))
    return {"kind": kind, "freq": float(rng.uniform(4, 20)), "amp": float(rng.uniform(0.1, 0.4))}


def _distractor(rng: np.random.Generator, index: int) -> SynthInstance:
    kind = str(rng.choice(["box", "sphere", "cylinder", "cone", "capsule"]))
    a, b, c = rng.uniform(0.3, 1.0, size=3)
    if kind == "box":
        mesh = trimesh.creation.box(extents=[a, b, c])
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=a)
        mesh.vertices *= [1.0, b / a, 1.0]
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=a / 2, height=b, sections=24)
    elif kind == "cone":
        mesh = trimesh.creation.cone(radius=a / 2, height=b, sections=24)
    else:
        mesh = trimesh.creation.capsule(height=b, radius=a / 3, count=[12, 12])
    mesh.vertices = mesh.vertices @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # z up -> y up
    mesh, factor = normalize_nocs(mesh)
    return SynthInstance("distractor", mesh, f"distractor-{kind}-{index}", {"kind": kind})


def _metric_size(rng: np.random.Generator, inst: SynthInstance) -> np.ndarray:
    """The instance's own metric size, else one drawn from its category's range (a category
    without one: 5-12 cm tall)."""
    if inst.metric_size is not None:
        return np.asarray(inst.metric_size, dtype=np.float64)
    ext = np.asarray(inst.mesh.extents, dtype=np.float64)
    if inst.category in METRIC_SIZE_RANGES:
        axis, lo, hi = METRIC_SIZE_RANGES[inst.category]
    else:
        axis, lo, hi = 1, 0.05, 0.12
    return ext * rng.uniform(lo, hi) / ext[axis]


def _draw_range(rng: np.random.Generator, r: tuple[int, int] | int, name: str) -> int:
    lo, hi = (r, r) if isinstance(r, int) else r
    if lo < 0 or hi < lo:
        raise InvalidInputError(f"{name} must be a count or a (min, max) range, got {r}")
    return int(rng.integers(lo, hi + 1))


def sample_scene(
    seed: int,
    intrinsics: CameraIntrinsics | None = None,
    split: str = "train",
    n_objects: tuple[int, int] | int = (1, 6),
    user_meshes: Sequence[SynthInstance] | None = None,
    n_distractors: tuple[int, int] | int = (0, 2),
    categories: Sequence[str] = CATEGORIES,
) -> Scene:
    """Sample a table-top scene (deterministic in ``seed`` and ``split``).

    Args:
        seed: scene seed.
        intrinsics: the camera (default :meth:`CameraIntrinsics.camera25`).
        split: ``"train"``, ``"val"`` or ``"test"``; procedural instance seeds come from the
            split's disjoint range in :data:`SPLITS`, so test shapes are never trained on.
        n_objects: count or inclusive ``(min, max)`` of category objects.
        user_meshes: if given, category objects are drawn from these instances (e.g. from
            :func:`load_user_mesh`) instead of the procedural generator: a category uniformly
            among theirs, then one of its instances uniformly. Each is placed at its
            ``metric_size`` when it has one, else at a size drawn from its category's range.
        n_distractors: count or inclusive range of distractor primitives.
        categories: the categories to draw from (procedural generation only).

    Objects whose footprint cannot be placed without overlap are dropped.
    """
    intrinsics = intrinsics or CameraIntrinsics.camera25()
    if split not in SPLITS:
        raise InvalidInputError(f"split {split!r} is not valid. Valid: {list(SPLITS)}")
    bad = [c for c in categories if c not in CATEGORIES]
    if bad or not categories:
        raise InvalidInputError(f"categories {bad} are not valid. Valid: {list(CATEGORIES)}")
    if user_meshes is not None and len(user_meshes) == 0:
        raise InvalidInputError("user_meshes is empty; pass None for procedural objects")
    rng = np.random.default_rng([int(seed), list(SPLITS).index(split)])
    n_obj = _draw_range(rng, n_objects, "n_objects")
    n_dis = _draw_range(rng, n_distractors, "n_distractors")

    by_category: dict[str, list[SynthInstance]] = {}
    for inst in user_meshes or ():
        by_category.setdefault(inst.category, []).append(inst)
    user_categories = sorted(by_category)
    instances: list[SynthInstance] = []
    for i in range(n_obj):
        if user_meshes is not None:
            group = by_category[user_categories[int(rng.integers(len(user_categories)))]]
            instances.append(group[int(rng.integers(len(group)))])
        else:
            cat = str(rng.choice(list(categories)))
            instances.append(generate_instance(cat, instance_seed(split, seed, i)))
    instances += [_distractor(rng, i) for i in range(n_dis)]

    T_wc = _camera_pose(rng, np.array([*rng.uniform(-0.03, 0.03, 2), 0.0]))
    dist = float(np.linalg.norm(T_wc[:3, 3]))
    place_r = float(np.clip(0.35 * dist, 0.12, 0.35))
    R_cw, t_cw = T_wc[:3, :3].T, -T_wc[:3, :3].T @ T_wc[:3, 3]

    placed: list[tuple[np.ndarray, float]] = []
    objects: list[SceneObject] = []
    for inst in instances:
        size = _metric_size(rng, inst)
        radius = 0.5 * float(np.hypot(size[0], size[2]))
        for _ in range(50):
            xy = rng.uniform(-place_r, place_r, 2)
            if all(np.linalg.norm(xy - q) > radius + r + 0.005 for q, r in placed):
                break
        else:
            continue
        placed.append((xy, radius))
        R_wo = rotation_about_axis("z", rng.uniform(0, 2 * np.pi)) @ _R_WORLD_FROM_UPRIGHT
        p_world = np.array([xy[0], xy[1], size[1] / 2])
        objects.append(SceneObject(
            inst.category, inst, R_cw @ R_wo, R_cw @ p_world + t_cw, size,
            _random_color(rng), _random_texture(rng), inst.category == "distractor"))

    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-1.0, -0.2), -rng.uniform(0.3, 1.0)])
    return Scene(int(seed), split, intrinsics, T_wc, objects, _random_color(rng) * 0.8 + 0.1,
                 _random_texture(rng), light / np.linalg.norm(light), float(rng.uniform(0.2, 0.45)))
