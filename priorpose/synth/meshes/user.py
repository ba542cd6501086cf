"""User meshes: any trimesh-readable file, brought into the NOCS canonical frame.

:func:`load_user_mesh` reads one file; :class:`UserMeshSet` is the meshes of a dataset of the
user's own objects, by category (what ``priorpose synth --meshes`` renders).

Conventions: the NOCS canonical frame is y up, centred on the tight box, box diagonal 1
(docs/conventions.md). A file's up axis (``up``) is turned to +y by a rotation about x (for
``±z``, ``-y``) or z (for ``±x``); canonical (x, y, z) in the file's axes:

    up:  +y: ( x,  y,  z)   -y: ( x, -y, -z)   +z: ( x,  z, -y)
         -z: ( x, -z,  y)   +x: (-y,  x,  z)   -x: ( y, -x,  z)

so the other two file axes must already be the category's (for a mug, the handle along
canonical +x). Units (``unit``): the file's coordinates are metres, centimetres or
millimetres; they matter only when the mesh keeps its metric size.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from priorpose.errors import InvalidInputError
from priorpose.synth.meshes._build import normalize_nocs
from priorpose.synth.meshes.instance import SynthInstance

__all__ = ["load_user_mesh", "read_triangle_mesh", "find_mesh_files", "canonical_up",
           "UserMeshSet", "MESH_SUFFIXES", "UP_AXES", "MESH_UNITS", "PLAUSIBLE_DIAGONAL_M"]

#: File name extensions of the mesh files looked for in folders (formats trimesh reads).
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")

#: Metres per file unit.
MESH_UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Box diagonals (m) a mesh that keeps its metric size may have: outside, its unit is wrong.
PLAUSIBLE_DIAGONAL_M = (0.01, 3.0)

# Rotations taking the declared up axis of a file to canonical +y.
_UP_TO_Y = {
    "y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
    "-x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),
}

#: The up axes a mesh file may declare (``+y`` is the same as ``y``).
UP_AXES: tuple[str, ...] = tuple(_UP_TO_Y)


def canonical_up(axis: str) -> str:
    """``"+z"`` -> ``"z"``: the name of a declared up axis in :data:`UP_AXES`."""
    a = str(axis).strip().lower()
    a = a[1:] if a.startswith("+") else a
    if a not in _UP_TO_Y:
        raise InvalidInputError(f"up axis {axis!r} is not valid. Valid: "
                                f"{sorted(UP_AXES + tuple('+' + u for u in 'xyz'))}")
    return a


def find_mesh_files(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """Mesh files of ``paths``: files as given, folders searched recursively for
    :data:`MESH_SUFFIXES` (sorted).

    Raises:
        InvalidInputError: a path does not exist, or no mesh file was found.
    """
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    out: list[Path] = []
    for m in items:
        p = Path(m)
        if p.is_dir():
            out += sorted(q for q in p.rglob("*") if q.suffix.lower() in MESH_SUFFIXES
                          and q.is_file())
        elif p.is_file():
            out.append(p)
        else:
            raise InvalidInputError(f"mesh path {p} does not exist")
    if not out:
        raise InvalidInputError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) in "
                                f"{[str(i) for i in items]}")
    return out


def read_triangle_mesh(path: str | Path, error: type[Exception] = InvalidInputError,
                       materials: bool = True) -> trimesh.Trimesh:
    """The triangle mesh in ``path`` (any format trimesh reads), or ``error`` naming the file.

    ``materials=False`` skips an OBJ's materials and textures (geometry only, faster).
    """
    try:
        kw = {} if materials else {"skip_materials": True}
        loaded = trimesh.load(path, force="mesh", **kw)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise error(f"cannot read mesh {path}: {e}") from e
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise error(f"{path} holds no triangles")
    return loaded


def load_user_mesh(path: str | Path, category: str, declared_up: str = "y",
                   instance_id: str | None = None, unit: str | None = None) -> SynthInstance:
    """Read a mesh file and normalize it as NOCS (tight box centred, diagonal 1, y up).

    Args:
        path: any format trimesh reads (obj, ply, stl, glb, off, ...); scenes are merged.
        category: the category the object stands for (free text, e.g. ``"mug"``).
        declared_up: the file's up axis, one of :data:`UP_AXES` (``+y`` etc. too); it
            becomes +y. The other axes must already follow the category's canonical convention.
        instance_id: the name used as model id; default ``"user-<file stem>"``.
        unit: the file's unit (a key of :data:`MESH_UNITS`): the instance keeps its metric
            size in scenes (:attr:`SynthInstance.metric_size`). None: scenes scale it to the
            category's size range.

    Raises:
        InvalidInputError: the file is missing or holds no triangles, the up axis or unit is
            not valid, or with ``unit`` the mesh's box diagonal is outside
            :data:`PLAUSIBLE_DIAGONAL_M` (the message proposes the unit that fits).
    """
    declared_up = canonical_up(declared_up)
    if unit is not None and unit not in MESH_UNITS:
        raise InvalidInputError(f"mesh unit {unit!r} is not valid. Valid: {list(MESH_UNITS)}")
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"mesh file not found: {path}")
    mesh = read_triangle_mesh(path).copy()
    mesh.vertices = mesh.vertices @ _UP_TO_Y[declared_up].T
    mesh, factor = normalize_nocs(mesh)
    metric = None
    if unit is not None:
        diag = MESH_UNITS[unit] / factor
        lo, hi = PLAUSIBLE_DIAGONAL_M
        if not lo <= diag <= hi:
            fits = [f"in {u!r} it is {m / factor:.3g} m" for u, m in MESH_UNITS.items()
                    if lo <= m / factor <= hi]
            raise InvalidInputError(
                f"mesh {path} is {diag:.4g} m across (box diagonal) read in {unit!r}, outside "
                f"{lo}-{hi} m: its coordinates are in another unit"
                + (f" ({', '.join(fits)}): pass that unit" if fits else ""))
        metric = np.asarray(mesh.extents, dtype=np.float64) * diag
    hd = np.array([1.0, 0.0, 0.0]) if category == "mug" else None
    return SynthInstance(category, mesh, instance_id or f"user-{path.stem}",
                         {"nocs_factor": factor, "source": str(path)}, hd, metric)


def _model_id(category: str, path: Path) -> str:
    return f"{category}-" + re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)


@dataclass(frozen=True)
class UserMeshSet:
    """The meshes of a dataset of the user's own objects, by category.

    Attributes:
        root: the folder (absolute).
        files: ``((category, (file, ...)), ...)``, categories sorted, files relative to
            ``root`` and sorted.
        up: the files' up axis (:data:`UP_AXES`), the same for all.
        unit: the files' unit when the meshes keep their metric size, else None (scaled to
            the category's size range in each scene).

    Build it with :meth:`from_folder`.
    """

    root: str
    files: tuple[tuple[str, tuple[str, ...]], ...]
    up: str = "y"
    unit: str | None = None

    @classmethod
    def from_folder(cls, root: str | Path, category: str | None = None, up: str = "y",
                    unit: str | None = None) -> UserMeshSet:
        """The meshes of ``root``: all of them (recursively) as ``category``, or, without
        ``category``, one category per subfolder ``root/<category>/`` (its meshes, recursively).

        Raises:
            InvalidInputError: ``root`` is not a folder; it holds no meshes; without
                ``category`` it has mesh files outside the category folders or no category
                folder with meshes; a category name is ``"distractor"`` or has spaces; the up
                axis or unit is not valid.
        """
        base = Path(root).expanduser().resolve()
        if not base.is_dir():
            raise InvalidInputError(f"mesh folder {root} does not exist")
        up = canonical_up(up)
        if unit is not None and unit not in MESH_UNITS:
            raise InvalidInputError(f"mesh unit {unit!r} is not valid. Valid: {list(MESH_UNITS)}")
        groups: dict[str, list[Path]] = {}
        if category is not None:
            groups[category] = find_mesh_files(base)
        else:
            loose = sorted(p.name for p in base.iterdir()
                           if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
            if loose:
                raise InvalidInputError(
                    f"{base} holds mesh files outside category folders ({loose[:3]}): put "
                    f"each category's meshes in {base}/<category>/, or pass --category NAME "
                    "to make all meshes of the folder one category")
            for sub in sorted(p for p in base.iterdir() if p.is_dir() and not
                              p.name.startswith(".")):
                found = [q for q in sorted(sub.rglob("*")) if q.is_file()
                         and q.suffix.lower() in MESH_SUFFIXES]
                if found:
                    groups[sub.name] = found
            if not groups:
                raise InvalidInputError(
                    f"no category folders with meshes ({', '.join(MESH_SUFFIXES)}) in {base}: "
                    "expected <folder>/<category>/*.obj|ply|glb|stl, or pass --category NAME")
        for c in groups:
            if not c or any(ch.isspace() for ch in c) or c == "distractor":
                raise InvalidInputError(f"category name {c!r} is not valid: it must be non-"
                                        "empty, without spaces, and not 'distractor'")
        files = tuple((c, tuple(str(p.relative_to(base)) for p in groups[c]))
                      for c in sorted(groups))
        return cls(str(base), files, up, unit)

    @property
    def categories(self) -> tuple[str, ...]:
        """The categories, sorted (the dataset's class table)."""
        return tuple(c for c, _ in self.files)

    def instances(self) -> tuple[SynthInstance, ...]:
        """Every mesh as a :class:`SynthInstance` with model id ``"<category>-<file stem>"``
        (made unique with ``-2``, ``-3``...); loaded once per process."""
        return _load_set(self)

    def recipe(self) -> dict[str, Any]:
        """JSON-ready: root, up, unit and the files by category."""
        return {"root": self.root, "up": self.up, "unit": self.unit,
                "files": {c: list(f) for c, f in self.files}}


@functools.lru_cache(maxsize=4)
def _load_set(meshes: UserMeshSet) -> tuple[SynthInstance, ...]:
    out: list[SynthInstance] = []
    seen: set[str] = set()
    for category, files in meshes.files:
        for rel in files:
            path = Path(meshes.root) / rel
            mid = base = _model_id(category, path)
            k = 1
            while mid in seen:
                k += 1
                mid = f"{base}-{k}"
            seen.add(mid)
            out.append(load_user_mesh(path, category, meshes.up, mid, meshes.unit))
    return tuple(out)
