"""A tiny test renderer: one posed object on a table, depth by Open3D ray casting."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh
from priorpose.backends.base import ObservationBatch
from priorpose.core import CameraIntrinsics, CategoryPrior, Detection, ObjectPose, RGBDFrame
from priorpose.core.prior import default_symmetry
from priorpose.geometry import rotation_about_axis
from priorpose.observation import extract_observation

INTRINSICS = CameraIntrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)


def tabletop_rotation(yaw_rad: float, elevation_deg: float) -> np.ndarray:
    """R (NOCS -> camera) of an upright object seen from ``elevation_deg`` above the table."""
    e = np.radians(elevation_deg)
    up = np.array([0.0, -np.cos(e), -np.sin(e)])  # world up in the OpenCV camera frame
    x = np.array([1.0, 0.0, 0.0])
    return np.stack([x, up, np.cross(x, up)], 1) @ rotation_about_axis("y", yaw_rad)


@dataclass
class View:
    gt: ObjectPose
    batch: ObservationBatch


def _tmesh(mesh: trimesh.Trimesh) -> o3d.t.geometry.TriangleMesh:
    return o3d.t.geometry.TriangleMesh(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, np.int32)),
    )


def render_view(mesh_nocs: trimesh.Trimesh, category: str, prior_points: np.ndarray, *,
                yaw: float, elevation: float = 35.0, distance: float = 0.7, scale: float = 0.2,
                noise_m: float = 0.001, table: bool = True, seed: int = 0) -> View:
    """Render ``mesh_nocs`` (NOCS frame) posed on a table; the batch holds its observation."""
    rng = np.random.default_rng(seed)
    R = tabletop_rotation(yaw, elevation)
    t = np.array([0.04, 0.02, distance])
    ext = mesh_nocs.extents
    size = scale * ext / np.linalg.norm(ext)
    obj = mesh_nocs.copy()
    obj.apply_scale(scale)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    obj.apply_transform(T)

    rc = o3d.t.geometry.RaycastingScene()
    obj_id = rc.add_triangles(_tmesh(obj))
    if table:
        bottom = t - R[:, 1] * size[1] / 2
        slab = trimesh.creation.box(extents=[2.0, 0.01, 2.0])
        Tt = np.eye(4)
        Tt[:3, :3] = R
        Tt[:3, 3] = bottom - R[:, 1] * 0.005
        slab.apply_transform(Tt)
        rc.add_triangles(_tmesh(slab))
    K = INTRINSICS
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(K.K), o3d.core.Tensor(np.eye(4)), K.width, K.height)
    hit = rc.cast_rays(rays)
    t_hit = hit["t_hit"].numpy()
    r = rays.numpy()
    depth = (r[..., 2] + r[..., 5] * t_hit).astype(np.float32)  # z of origin + t * direction
    depth[~np.isfinite(depth)] = 0.0
    depth = np.where(depth > 0, depth + rng.normal(0, noise_m, depth.shape), 0).astype(np.float32)
    mask = hit["geometry_ids"].numpy() == obj_id
    color = np.full((K.height, K.width, 3), 128, np.uint8)
    frame = RGBDFrame(color, depth, K)
    obs = extract_observation(color, depth, K, mask, n_points=1024, rng=rng)
    assert obs is not None, "the object is not visible"
    prior = CategoryPrior(category, prior_points, default_symmetry(category))
    batch = ObservationBatch(frame, [Detection(mask, category)], [obs], [category], [prior])
    return View(ObjectPose(category, R, t, size), batch)
