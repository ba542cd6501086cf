"""A video of one pick: MuJoCo's scene camera with the estimate and the grasp drawn on it.

Every frame shows the simulation from the fixed camera whose RGB-D frame the estimator saw
(``scene_cam``), with, drawn by :mod:`priorpose.viz` in the camera's intrinsics:

- each object's estimated box and axes (solid, its category's colour) and its true box
  (dashed), the target labelled ``target``;
- the planned grasp (white): the two fingers at the planned opening, the palm, the approach
  stem and the grasp frame's axes at the TCP (x red, y green = closing, z blue = approach);
- a caption: seed, category, pose source, the grasp's template family (side, handle, ...),
  the phase of the pick, and at the end the outcome.

MP4 (H.264 through imageio's bundled ffmpeg, ``imageio-ffmpeg``) or, for a ``.gif`` path,
an animated GIF (Pillow).
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
from pick_scene import TableScene

from priorpose.core import CameraIntrinsics, ObjectPose
from priorpose.grasp import GraspCandidate
from priorpose.viz import draw_grasp, draw_poses
from priorpose.viz.labels import draw_label, font_for_height, text_size

__all__ = ["PickRecorder", "scaled_intrinsics"]


def scaled_intrinsics(K: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """``K`` for the same camera rendered at ``width x height`` pixels (pixel centres kept)."""
    sx, sy = width / K.width, height / K.height
    return CameraIntrinsics(K.fx * sx, K.fy * sy, (K.cx + 0.5) * sx - 0.5,
                            (K.cy + 0.5) * sy - 0.5, width, height)


class PickRecorder:
    """Renders, annotates and writes the frames of one pick (``execute_pick(recorder=...)``).

    Args:
        model: the compiled MuJoCo scene (with the ``scene_cam`` camera).
        scene: the table scene (camera intrinsics and extrinsics).
        path: the ``.mp4`` or ``.gif`` to write.
        poses_cam: the poses the planner was given, camera frame (failures are not drawn).
        gt_cam: the true poses, camera frame.
        candidate: the planned grasp (world frame), or None when planning failed.
        finger_depth: the gripper's finger length behind the TCP (m).
        caption: the caption's fixed part.
        size: ``(height, width)`` of the video; at most the model's offscreen buffer.
        every: simulation steps per video frame.
        fps: frames per second of the file.
    """

    def __init__(self, model: mujoco.MjModel, scene: TableScene, path: Path,
                 poses_cam: list[ObjectPose], gt_cam: list[ObjectPose],
                 candidate: GraspCandidate | None, finger_depth: float, caption: str,
                 size: tuple[int, int] = (480, 640), every: int = 25, fps: int = 20) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.path, self.every, self.fps, self.caption = Path(path), int(every), fps, caption
        self.height, self.width = size
        self.renderer = mujoco.Renderer(model, self.height, self.width)
        self.K = scaled_intrinsics(scene.intrinsics, self.width, self.height)
        self.poses, self.gt = poses_cam, gt_cam
        self.labels = [("target " if k == scene.target else "") + f"{p.category} {p.score:.2f}"
                       for k, p in enumerate(poses_cam)]
        self.grasp = None
        if candidate is not None:
            T_cam = np.linalg.inv(scene.T_world_from_cam) @ candidate.T_cam_from_grasp
            self.grasp = (T_cam, candidate.width)
            self.caption += f" · {candidate.label} grasp"
        self.finger_depth = finger_depth
        self.frames = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._gif: list[np.ndarray] | None = [] if self.path.suffix == ".gif" else None
        self._writer = None
        if self._gif is None:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(self.path, fps=fps, codec="libx264", quality=7,
                                              macro_block_size=16, ffmpeg_log_level="error")

    def annotate(self, rgb: np.ndarray, text: str) -> np.ndarray:
        """``rgb`` ``(H, W, 3)`` with the poses, the grasp and a caption drawn on it."""
        img = draw_poses(rgb, self.K, self.poses, gt=self.gt, labels=self.labels)
        if self.grasp is not None:
            T, width = self.grasp
            img = draw_grasp(img, self.K, T, width, self.finger_depth)
        from PIL import Image, ImageDraw

        pil = Image.fromarray(img)
        font = font_for_height(self.height)
        w, h = text_size(font, text)
        x0 = max((self.width - w - 10) // 2, 0)
        draw_label(ImageDraw.Draw(pil), (x0, self.height - h - 12, x0 + w + 10, self.height - 4),
                   text, (255, 255, 255), font)
        return np.asarray(pil)

    def _write(self, img: np.ndarray) -> None:
        if self._gif is not None:
            self._gif.append(img)
        else:
            self._writer.append_data(img)  # type: ignore[union-attr]
        self.frames += 1

    def step(self, data: mujoco.MjData, step: int, phase: str) -> None:
        """Record the state every ``every`` steps (``execute_pick`` calls this each step)."""
        if step % self.every:
            return
        self.renderer.update_scene(data, camera="scene_cam")
        self._write(self.annotate(self.renderer.render(), f"{self.caption} · {phase}"))

    def still(self, data: mujoco.MjData, text: str, seconds: float = 1.0) -> None:
        """Hold the current state for ``seconds`` with ``text`` (e.g. a planning failure)."""
        self.renderer.update_scene(data, camera="scene_cam")
        img = self.annotate(self.renderer.render(), f"{self.caption} · {text}")
        for _ in range(max(1, round(seconds * self.fps))):
            self._write(img)

    def close(self) -> Path:
        """Finish the file; returns its path."""
        if self._gif is not None:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._gif]
            frames[0].save(self.path, save_all=True, append_images=frames[1:],
                           duration=round(1000 / self.fps), loop=0)
        elif self._writer is not None:
            self._writer.close()
        self.renderer.close()
        return self.path
