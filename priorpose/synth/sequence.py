"""Rendered sequences: a camera moving around a table-top scene, ground truth in every frame.

Convention: the scene's world frame (z up, table top at z = 0) stays fixed and so do the
objects; only the camera moves. A camera path is ``(F, 4, 4)`` ``T_world_from_cam`` (OpenCV
camera, metres), one per frame. In frame ``f`` each object's ground truth is its pose in that
frame's camera (``p_cam = ||s|| R p_nocs + t``); the object keeps its instance id (its value
in the instance mask, ``1 + its index in scene.objects``) in every frame, so the id is the
object's identity across the sequence. The light is fixed in the world, so shading changes
with the view as it would in a room.

    >>> scene = sample_scene(3, split="test", n_objects=3)      # doctest: +SKIP
    >>> path = orbit_camera_path(scene, n_frames=30)            # doctest: +SKIP
    >>> frames = render_sequence(scene, path)                   # doctest: +SKIP
    >>> frames[5].objects[0].rotation  # GT of object id 1 in frame 5  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError
from priorpose.synth.noise import DepthNoise
from priorpose.synth.render import RenderedScene, render_scene
from priorpose.synth.scene import Scene, look_at
from priorpose.synth.sensors.base import DepthSensor

__all__ = ["orbit_camera_path", "scene_seen_from", "render_sequence"]


def _table_target(T_world_from_cam: np.ndarray) -> np.ndarray:
    """``(3,)`` where the camera's optical axis meets the table plane z = 0 (world, m)."""
    c, z = T_world_from_cam[:3, 3], T_world_from_cam[:3, 2]
    if not z[2] < -1e-6 or not c[2] > 0:
        raise InvalidInputError("the scene's camera does not look down at the table (z = 0)")
    return c - (c[2] / z[2]) * z


def orbit_camera_path(
    scene: Scene,
    n_frames: int,
    step_deg: float = 1.5,
    elevation_swing_deg: float = 5.0,
    distance_swing: float = 0.05,
    start_deg: float = 0.0,
) -> np.ndarray:
    """``(F, 4, 4)`` ``T_world_from_cam``: the scene's camera circling the table.

    Frame 0 is the scene's own camera (turned ``start_deg`` about the table's vertical). The
    camera keeps looking at the point where its optical axis meets the table and keeps its
    roll; from frame to frame it turns ``step_deg`` about the vertical through that point,
    while its elevation swings by up to
    ``elevation_swing_deg`` and its distance by up to ``distance_swing`` (a fraction) over one
    sine period across the sequence, as a hand-held camera moving round a table would.

    Args:
        scene: from :func:`~priorpose.synth.sample_scene`.
        n_frames: ``F >= 1``.
        step_deg: azimuth step per frame (degrees; 1.5 at 30 fps is 45 deg/s).
        elevation_swing_deg: amplitude of the elevation change (degrees).
        distance_swing: amplitude of the distance change, a fraction of the distance.
        start_deg: the azimuth of frame 0 from the scene's own camera (degrees; another
            start gives another sequence of the same scene).
    """
    if not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise InvalidInputError(f"n_frames must be a positive integer, got {n_frames!r}")
    if not 0 <= distance_swing < 0.5:
        raise InvalidInputError(f"distance_swing must be in [0, 0.5), got {distance_swing}")
    T0 = np.asarray(scene.T_world_from_cam, dtype=np.float64)
    target = _table_target(T0)
    offset = T0[:3, 3] - target
    dist = float(np.linalg.norm(offset))
    elev0 = float(np.arcsin(offset[2] / dist))
    azim0 = float(np.arctan2(offset[1], offset[0]))
    level = look_at(T0[:3, 3], target)[:3, :3]
    R_roll = level.T @ T0[:3, :3]  # a rotation about the optical axis
    roll = float(np.arctan2(R_roll[1, 0], R_roll[0, 0]))
    path = np.empty((int(n_frames), 4, 4))
    for f in range(int(n_frames)):
        phase = np.sin(2 * np.pi * f / max(int(n_frames) - 1, 1))
        elev = np.clip(elev0 + np.radians(elevation_swing_deg) * phase, np.radians(10),
                       np.radians(80))
        azim = azim0 + np.radians(start_deg) + np.radians(step_deg) * f
        d = dist * (1.0 + distance_swing * phase)
        centre = target + d * np.array([np.cos(elev) * np.cos(azim),
                                        np.cos(elev) * np.sin(azim), np.sin(elev)])
        path[f] = look_at(centre, target, roll)
    if start_deg == 0:
        path[0] = T0
    return path


def scene_seen_from(scene: Scene, T_world_from_cam: np.ndarray) -> Scene:
    """The same world seen from another camera: ``scene`` with its camera replaced and every
    object's pose (and the light direction) expressed in the new camera frame."""
    T_new = np.asarray(T_world_from_cam, dtype=np.float64)
    check_shape(T_new, "4 4", name="T_world_from_cam")
    # camera frame of the scene -> camera frame of T_new
    T_new_from_old = np.linalg.inv(T_new) @ np.asarray(scene.T_world_from_cam, np.float64)
    A, b = T_new_from_old[:3, :3], T_new_from_old[:3, 3]
    objects = [dataclasses.replace(o, rotation=A @ o.rotation, translation=A @ o.translation + b)
               for o in scene.objects]
    return dataclasses.replace(scene, T_world_from_cam=T_new, objects=objects,
                               light_dir_cam=A @ scene.light_dir_cam)


def render_sequence(
    scene: Scene,
    camera_path: np.ndarray | Sequence[np.ndarray],
    noise: DepthNoise | None = None,
    seed: int | None = None,
    nthreads: int = 0,
    sensor: DepthSensor | None = None,
) -> list[RenderedScene]:
    """Render ``scene`` from every camera of ``camera_path``.

    Args:
        scene: from :func:`~priorpose.synth.sample_scene`.
        camera_path: ``(F, 4, 4)`` ``T_world_from_cam`` per frame (e.g.
            :func:`orbit_camera_path`).
        noise: the depth noise model (None: exact depth, or ``sensor``'s).
        seed: seed of the colour/depth noise (default: the scene seed); frame ``f`` draws from
            ``(seed, f)``, so frames differ in their noise and the same seed gives the same
            frames.
        nthreads: Open3D raycasting threads (0 = all cores).
        sensor: a depth-sensor model (:func:`priorpose.synth.sensors.build_sensor`) that
            makes every frame's depth (``(H, W)`` m registered to that frame's camera) instead
            of ``noise`` (give one of the two); it measures each frame from that frame's
            generator, after the colour noise.

    Returns:
        ``F`` rendered frames; ``frames[f].objects[k]`` is the ground truth of object
        ``k + 1`` in frame ``f``'s camera, ``frames[f].scene.T_world_from_cam`` its camera.
    """
    path = np.asarray(camera_path, dtype=np.float64)
    check_shape(path, "F 4 4", name="camera_path")
    if len(path) == 0:
        raise InvalidInputError("camera_path holds no camera: pass (F, 4, 4) with F >= 1")
    base = scene.seed if seed is None else int(seed)
    out = []
    for f, T in enumerate(path):
        frame_seed = int(np.random.SeedSequence([base, f]).generate_state(1)[0])
        out.append(render_scene(scene_seen_from(scene, T), noise, seed=frame_seed,
                                nthreads=nthreads, sensor=sensor))
    return out
