"""Hand-made scenes for the data tests (no renderer needed): planar patches of known pose."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import RGBDFrame
from priorpose.geometry.rotations import rotation_about_axis

SMALL_CAM = CameraIntrinsics(80.0, 80.0, 47.5, 35.5, 96, 72)


def patch_scene(cam: CameraIntrinsics = SMALL_CAM, seed: int = 0, categories=("mug", "bowl")):
    """A rendered-scene look-alike: each object is the NOCS face z = 0.2 seen by the camera.

    Depth, mask and NOCS map are exactly consistent with the objects' poses.
    """
    rng = np.random.default_rng(seed)
    H, W = cam.height, cam.width
    depth = np.zeros((H, W), np.float32)
    mask = np.full((H, W), 255, np.uint8)
    nocs = np.full((H, W, 3), np.nan, np.float32)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    vs, us = np.mgrid[0:H, 0:W]
    rays = np.stack([(us - cam.cx) / cam.fx, (vs - cam.cy) / cam.fy, np.ones_like(us, float)], -1)
    objects = []
    for k, cat in enumerate(categories):
        # face the camera: NOCS +z towards -z_cam, small tilt
        R = rotation_about_axis("y", np.pi + rng.uniform(-0.3, 0.3)) @ rotation_about_axis(
            "x", rng.uniform(-0.3, 0.3))
        t = np.array([-0.08 + 0.16 * k, rng.uniform(-0.02, 0.02), 0.6 + 0.1 * k])
        size = np.array([0.12, 0.1, 0.08]) * (1 + 0.2 * k)
        s = float(np.linalg.norm(size))
        n_cam = R[:, 2]
        p0 = t + s * R @ np.array([0, 0, 0.2])
        lam = (p0 @ n_cam) / (rays @ n_cam)
        p = rays * lam[..., None]
        q = (p - t) @ R / s
        inside = (np.abs(q[..., 0]) < size[0] / s / 2) & (np.abs(q[..., 1]) < size[1] / s / 2)
        closer = inside & ((depth == 0) | (p[..., 2] < depth))
        depth[closer] = p[..., 2][closer]
        mask[closer] = k + 1
        nocs[closer] = q[closer]
        pts = rng.uniform(-0.5, 0.5, (1024, 3)) * size / s
        objects.append(SimpleNamespace(
            instance_id=k + 1, category=cat, rotation=R, translation=t, scale=s, size=size,
            handle_visible=bool(k % 2), model_id=f"{cat}_{seed}_{k}",
            model_points=pts.astype(np.float32), is_distractor=False))
    objects.append(SimpleNamespace(
        instance_id=9, category=None, rotation=np.eye(3), translation=np.zeros(3), scale=1.0,
        size=np.ones(3), handle_visible=True, model_id="distractor_box", model_points=None,
        is_distractor=True))
    frame = RGBDFrame(color, depth, cam)
    return SimpleNamespace(frame=frame, instance_mask=mask, nocs_map=nocs, objects=objects)
