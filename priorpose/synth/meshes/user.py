"""User meshes: any trimesh-readable file, brought into the NOCS canonical frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from priorpose.errors import InvalidInputError
from priorpose.synth.meshes._build import normalize_nocs
from priorpose.synth.meshes.instance import SynthInstance

__all__ = ["load_user_mesh", "read_triangle_mesh"]

# Rotations taking the declared up axis of a file to canonical +y.
_UP_TO_Y = {
    "y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
    "-x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),
}



def read_triangle_mesh(path: str | Path, error: type[Exception] = InvalidInputError) -> trimesh.Trimesh:
    """The triangle mesh in ``path`` (any format trimesh reads), or ``error`` naming the file."""
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise error(f"cannot read mesh {path}: {e}") from e
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise error(f"{path} holds no triangles")
    return loaded

def load_user_mesh(path: str | Path, category: str, declared_up: str = "y",
                   instance_id: str | None = None) -> SynthInstance:
    """Read a mesh file and normalize it as NOCS (tight box centred, diagonal 1, y up).

    Args:
        path: any format trimesh reads (obj, ply, stl, glb, off, ...); scenes are merged.
        category: the category the object stands for (free text, e.g. ``"mug"``).
        declared_up: the file's up axis, one of ``y, -y, z, -z, x, -x``; it becomes +y.
            The other axes must already follow the category's canonical convention.
        instance_id: the name used as model id; default ``"user-<file stem>"``.
    """
    if declared_up not in _UP_TO_Y:
        raise InvalidInputError(
            f"declared_up {declared_up!r} is not valid. Valid: {sorted(_UP_TO_Y)}"
        )
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"mesh file not found: {path}")
    mesh = read_triangle_mesh(path).copy()
    mesh.vertices = mesh.vertices @ _UP_TO_Y[declared_up].T
    mesh, factor = normalize_nocs(mesh)
    hd = np.array([1.0, 0.0, 0.0]) if category == "mug" else None
    return SynthInstance(category, mesh, instance_id or f"user-{path.stem}",
                         {"nocs_factor": factor, "source": str(path)}, hd)
