"""Track the objects of a rendered sequence and write a video of it.

A SynthNOCS test scene (``priorpose.synth``) seen by a camera circling the table
(``orbit_camera_path``), rendered with sensor noise; a :class:`priorpose.PoseTracker` around
the ``--config`` estimator follows its objects. Each video frame shows the tracked boxes and
axes (solid, ``#<track id> <category> <mode>``) over the ground-truth boxes (dashed), drawn by
:func:`priorpose.viz.draw_poses`, with a caption (frame, ms, how many objects were tracked
or re-detected). ``OUT/tracks.jsonl`` gets one line per frame: per tracked object its track
id, mode, category, the rendered object under most of its mask (``object_id``,
``object_category``: a distractor the classifier names is tracked too) and, for a category
object, the rotation and translation errors against its ground truth.

    python examples/tracking/track_video.py --out outputs/tracking --frames 60
    python examples/tracking/track_video.py --gt-masks --out outputs/tracking-gt

MP4 (H.264 through imageio's bundled ffmpeg: ``pip install 'priorpose[video]'``), or an
animated GIF for a ``--video`` path ending in ``.gif`` (Pillow).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from priorpose import CameraIntrinsics, Detection, ObjectPose, PoseEstimator, PoseTracker
from priorpose.core.symmetry import is_y_symmetric
from priorpose.geometry import geodesic_angle_deg, y_axis_angle_deg
from priorpose.synth import DepthNoise, orbit_camera_path, render_sequence, sample_scene
from priorpose.viz import draw_poses
from priorpose.viz.labels import draw_label, font_for_height, text_size


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="outputs/tracking", help="output folder")
    p.add_argument("--video", default=None, help="video file (default OUT/tracking.mp4)")
    p.add_argument("--seed", type=int, default=3, help="scene seed (SynthNOCS test split)")
    p.add_argument("--objects", type=int, default=4, help="category objects on the table")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--step-deg", type=float, default=1.5, help="camera turn per frame (deg)")
    p.add_argument("--camera", default="camera25",
                   help="'camera25', 'real275' or an intrinsics JSON file")
    p.add_argument("--config", default="default", help="estimator config or preset")
    p.add_argument("--detect-every", type=int, default=5,
                   help="run the segmenter every N frames (without --gt-masks)")
    p.add_argument("--gt-masks", action="store_true",
                   help="give the tracker the ground-truth masks and categories every frame "
                        "(an external detector) instead of the segmenter")
    p.add_argument("--fps", type=float, default=10.0)
    return p.parse_args(argv)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    """``img`` with ``text`` in a label box at its bottom left."""
    pil = Image.fromarray(img)
    font = font_for_height(pil.height)
    w, h = text_size(font, text)
    draw_label(ImageDraw.Draw(pil), (4, pil.height - h - 12, 4 + w + 10, pil.height - 4), text,
               (255, 255, 255), font)
    return np.asarray(pil)


class VideoWriter:
    """MP4 through imageio-ffmpeg, or a GIF through Pillow, by the path's suffix."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self._gif: list[Image.Image] | None = [] if path.suffix == ".gif" else None
        if self._gif is None:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                                              macro_block_size=8)

    def append(self, img: np.ndarray) -> None:
        if self._gif is not None:
            self._gif.append(Image.fromarray(img))
        else:
            self._writer.append_data(img)

    def close(self) -> None:
        if self._gif is not None:
            self._gif[0].save(self.path, save_all=True, append_images=self._gif[1:],
                              duration=int(1000 / self.fps), loop=0)
        else:
            self._writer.close()


def run(args: argparse.Namespace) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    video = Path(args.video) if args.video else out / "tracking.mp4"
    intrinsics = CameraIntrinsics.from_spec(args.camera)
    scene = sample_scene(args.seed, intrinsics, split="test", n_objects=args.objects,
                         n_distractors=1)
    t0 = time.perf_counter()
    frames = render_sequence(scene, orbit_camera_path(scene, args.frames, args.step_deg),
                             DepthNoise())
    print(f"rendered {len(frames)} frames in {time.perf_counter() - t0:.1f} s")
    tracker = PoseTracker(PoseEstimator.from_config(args.config),
                          detect_every=args.detect_every)
    writer = VideoWriter(video, args.fps)
    ms, ids = [], set()
    with open(out / "tracks.jsonl", "w") as log:
        for f, rendered in enumerate(frames):
            gt = [o for o in rendered.objects if not o.is_distractor and o.n_pixels >= 400]
            dets = [Detection(rendered.instance_mask == o.instance_id, o.category)
                    for o in gt] if args.gt_masks else None
            objects = tracker.update(rendered.frame, dets)
            ms.append(tracker.timings_ms["total"])
            rows = []
            for obj in objects:
                # the rendered object under most of the mask (255: the table or background)
                oid = int(np.argmax(np.bincount(rendered.instance_mask[obj.mask], minlength=256)))
                g = rendered.objects[oid - 1] if 0 < oid <= len(rendered.objects) else None
                row = {"track_id": obj.track_id, "mode": obj.mode,
                       "category": obj.pose.category, "status": obj.pose.status.value,
                       "object_id": None if g is None else oid,
                       "object_category": None if g is None else g.category}
                if obj.pose.ok and g is not None and not g.is_distractor:
                    sym = is_y_symmetric(g.category, int(g.handle_visible))
                    row["rotation_error_deg"] = (y_axis_angle_deg if sym else geodesic_angle_deg)(
                        g.rotation, obj.pose.rotation)
                    row["translation_error_cm"] = 100 * float(
                        np.linalg.norm(obj.pose.translation - g.translation))
                rows.append(row)
                if obj.track_id is not None:
                    ids.add(obj.track_id)
            log.write(json.dumps({"frame": f, "ms": ms[-1], "objects": rows}) + "\n")
            shown = [o for o in objects if o.pose.ok]
            img = draw_poses(rendered.frame.color, intrinsics, [o.pose for o in shown],
                             gt=[ObjectPose(o.category, o.rotation, o.translation, o.size)
                                 for o in gt],
                             labels=[f"#{o.track_id} {o.pose.category} {o.mode}" for o in shown])
            modes = [o.mode for o in objects]
            img = _caption(img, f"frame {f}  {ms[-1]:.0f} ms  tracked {modes.count('tracked')}"
                                f"  new {modes.count('new')}  re-detected "
                                f"{modes.count('redetected')}")
            writer.append(img)
            print(f"[{f}] {ms[-1]:.0f} ms  " + "  ".join(
                f"#{o.track_id}:{o.pose.category}:{o.mode}" for o in objects))
    writer.close()
    summary = {"video": str(video), "frames": len(frames), "track_ids": sorted(ids),
               "ms_per_frame": float(np.mean(ms)),
               "ms_per_frame_after_first": float(np.mean(ms[1:])) if len(ms) > 1 else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {video}, {out / 'tracks.jsonl'} and {out / 'summary.json'}")
    return summary


if __name__ == "__main__":
    run(parse_args())
