"""Mesh-building helpers shared by the category generators.

Convention: all builders work in an un-normalized canonical frame with y up; the category
modules call :func:`normalize_nocs` last, which centres the tight box and scales its diagonal
to 1 (the NOCS normalization).
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["revolve_profile", "sweep_tube", "box", "cylinder_x", "merge", "normalize_nocs"]

_Z_TO_Y = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])


def revolve_profile(profile: np.ndarray, sections: int = 48) -> trimesh.Trimesh:
    """Revolve a ``(P, 2)`` profile of ``(radius, y)`` points about the y axis.

    The profile should start and end on the axis (radius 0) so the solid is closed.
    """
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    mesh.apply_transform(_Z_TO_Y)  # trimesh revolves about z; our axis is y
    return mesh


def sweep_tube(path_xy: np.ndarray, radius: float, z: float = 0.0, sides: int = 16) -> trimesh.Trimesh:
    """A closed tube of circular cross-section swept along a ``(P, 2)`` path in the plane ``z``.

    The path lies in the x-y plane, so the binormal of every cross-section is +z.
    """
    p = np.asarray(path_xy, dtype=np.float64)
    tang = np.gradient(p, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    normal = np.stack([tang[:, 1], -tang[:, 0]], 1)  # in-plane, perpendicular to the path
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring_n = np.cos(a)[None, :, None] * np.concatenate([normal, np.zeros((len(p), 1))], 1)[:, None]
    ring_z = np.sin(a)[None, :, None] * np.array([0.0, 0.0, 1.0])
    centre = np.concatenate([p, np.full((len(p), 1), z)], 1)[:, None]
    verts = (centre + radius * (ring_n + ring_z)).reshape(-1, 3)
    faces = []
    n = len(p)
    for i in range(n - 1):
        for j in range(sides):
            a0, a1 = i * sides + j, i * sides + (j + 1) % sides
            b0, b1 = a0 + sides, a1 + sides
            faces += [[a0, b0, a1], [a1, b0, b1]]
    caps = np.array([p[0].tolist() + [z], p[-1].tolist() + [z]])
    c0, c1 = len(verts), len(verts) + 1
    for j in range(sides):
        faces.append([c0, j, (j + 1) % sides])
        last = (n - 1) * sides
        faces.append([c1, last + (j + 1) % sides, last + j])
    mesh = trimesh.Trimesh(np.vstack([verts, caps]), np.array(faces), process=True)
    mesh.fix_normals()
    return mesh


def box(extents: np.ndarray, center: np.ndarray, rotation: np.ndarray | None = None) -> trimesh.Trimesh:
    """An axis-aligned (or rotated) box with ``extents`` ``(3,)`` centred at ``center`` ``(3,)``."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = center
    return trimesh.creation.box(extents=np.asarray(extents, dtype=np.float64), transform=T)


def cylinder_x(radius: float, x0: float, x1: float, y: float = 0.0, z: float = 0.0,
               sections: int = 40) -> trimesh.Trimesh:
    """A closed cylinder along x from ``x0`` to ``x1`` with its axis at ``(y, z)``."""
    T = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])  # z axis -> x axis
    T[:3, 3] = [(x0 + x1) / 2, y, z]
    return trimesh.creation.cylinder(radius=radius, height=abs(x1 - x0), sections=sections,
                                     transform=T)


def merge(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Concatenate closed parts into one triangle mesh (no boolean union; parts may overlap)."""
    return trimesh.util.concatenate(parts)


def normalize_nocs(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, float]:
    """Centre ``mesh`` on its tight axis-aligned box and scale the box diagonal to 1.

    Returns the normalized copy and the scale factor applied (NOCS units per input unit).
    """
    lo, hi = mesh.bounds
    factor = 1.0 / float(np.linalg.norm(hi - lo))
    out = mesh.copy()
    out.vertices = (out.vertices - (lo + hi) / 2) * factor
    return out, factor
