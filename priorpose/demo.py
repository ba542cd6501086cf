"""The end-to-end demo: render a seeded scene, estimate every object, compare with the truth."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from priorpose.core.detection import Detection
from priorpose.core.pose import ObjectPose
from priorpose.core.pose_error import PoseError, pose_error
from priorpose.core.symmetry import is_y_symmetric
from priorpose.estimator import PoseEstimator

__all__ = ["DemoRow", "DemoResult", "run_demo", "format_table"]


@dataclass(frozen=True)
class DemoRow:
    """One object of the demo: how it was detected, its estimate and its errors."""

    mode: str  # "gt-masks" or "segmenter"
    category: str
    predicted_category: str
    status: str
    error: PoseError | None


@dataclass
class DemoResult:
    rows: list[DemoRow]
    out_dir: Path
    files: list[Path]
    seconds: dict[str, float] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)


def _gt_pose(o) -> ObjectPose:
    return ObjectPose(o.category, o.rotation, o.translation, o.size)


def _rows(mode: str, gts, poses: list[ObjectPose], cats: list[str]) -> list[DemoRow]:
    rows = []
    for o, p, c in zip(gts, poses, cats):
        err = pose_error(p, _gt_pose(o), is_y_symmetric(o.category, o.handle_visible)) if p.ok else None
        rows.append(DemoRow(mode, o.category, c, p.status.value if p.ok else p.message, err))
    return rows


def _match_by_mask(dets: list[Detection], instance_mask: np.ndarray, gts) -> list[int | None]:
    """For each detection, the GT object (index) its mask overlaps most (IoU > 0.5), or None."""
    out: list[int | None] = []
    for d in dets:
        best, best_iou = None, 0.5
        for k, o in enumerate(gts):
            m = instance_mask == o.instance_id
            iou = (m & d.mask).sum() / max((m | d.mask).sum(), 1)
            if iou > best_iou:
                best, best_iou = k, iou
        out.append(best)
    return out


def run_demo(out_dir: str | Path = "outputs/demo", seed: int = 15,
             config: str | dict | None = None) -> DemoResult:
    """Render SynthNOCS-style test scene ``seed``, estimate with ``config``, write pictures.

    Runs the estimator with the ground-truth masks and labels, and, when the config has a
    segmenter and a classifier, also with no masks at all (``predict(frame)``).
    """
    from priorpose.synth import render_scene, sample_scene
    from priorpose.synth.noise import DepthNoise
    from priorpose.viz import SHAPES_TITLE, draw_model_points, draw_poses

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scene = sample_scene(seed, split="test", n_objects=(3, 5))
    rendered = render_scene(scene, noise=DepthNoise())
    t_render = time.perf_counter() - t0
    frame = rendered.frame
    gts = [o for o in rendered.objects if not o.is_distractor and o.n_pixels >= 64]
    dets = [Detection(rendered.instance_mask == o.instance_id, o.category) for o in gts]

    t0 = time.perf_counter()
    est = PoseEstimator.from_config(config)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    poses = est.predict(frame, dets)
    t_pred = time.perf_counter() - t0
    rows = _rows("gt-masks", gts, poses, [o.category for o in gts])

    files = []
    overlay = draw_poses(frame.color, frame.intrinsics, poses, gt=[_gt_pose(o) for o in gts])
    files.append(out / "overlay.png")
    Image.fromarray(overlay).save(files[-1])
    models = [p.reconstruction.points_nocs if p.reconstruction is not None else
              est.priors[p.category].points if p.category in est.priors else None for p in poses]
    sources = [f"{p.category}: {'reconstruction' if p.reconstruction is not None else 'prior'}"
               for p in poses]
    files.append(out / "shapes.png")
    Image.fromarray(draw_model_points(frame.color, frame.intrinsics, poses, models,
                                      title=SHAPES_TITLE, labels=sources)).save(files[-1])
    files.append(out / "color.png")
    Image.fromarray(frame.color).save(files[-1])

    seconds = {"render": t_render, "build": t_build, "predict_gt_masks": t_pred}
    if est.segmenter is not None and est.classifier is not None:
        t0 = time.perf_counter()
        seg_dets = est.segmenter.segment(frame)
        auto = est.predict(frame, seg_dets)
        seconds["predict_no_masks"] = time.perf_counter() - t0
        match = _match_by_mask(seg_dets, rendered.instance_mask, gts)
        for p, k in zip(auto, match):
            if k is None:
                rows.append(DemoRow("segmenter", "(no GT)", p.category, "false positive", None))
            else:
                rows.extend(_rows("segmenter", [gts[k]], [p], [p.category]))
        found = {k for k in match if k is not None}
        for k, o in enumerate(gts):
            if k not in found:
                rows.append(DemoRow("segmenter", o.category, "-", "missed", None))
        files.append(out / "overlay_no_masks.png")
        Image.fromarray(draw_poses(frame.color, frame.intrinsics, auto,
                                   gt=[_gt_pose(o) for o in gts])).save(files[-1])
    return DemoResult(rows, out, files, seconds, est.config.to_dict())


def format_table(rows: list[DemoRow]) -> str:
    """A fixed-width table of the demo rows."""
    head = f"{'masks':<10} {'category':<9} {'predicted':<10} {'rot err':>8} {'trans err':>10} " \
           f"{'size err':>9}  status"
    lines = [head, "-" * len(head)]
    for r in rows:
        if r.error is None:
            e = f"{'-':>8} {'-':>10} {'-':>9}"
        else:
            e = (f"{r.error.rotation_deg:7.1f}° {r.error.translation_cm:8.2f}cm "
                 f"{100 * r.error.size_rel:8.1f}%")
        lines.append(f"{r.mode:<10} {r.category:<9} {r.predicted_category:<10} {e}  {r.status}")
    return "\n".join(lines)
