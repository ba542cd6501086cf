"""How much an object's pose depends on which of its points were sampled.

The estimator samples ``n_points`` of an object's depth points with a generator seeded by
``(config.seed, the object's mask)``. Running the same frames with ``seeds`` different
``config.seed`` values gives each object that many poses from different point samples; their
spread is the pose's sensitivity to the sample (``priorpose bench resampling``).

Per object (GT masks, objects estimated ok under every seed):

- rotation spread: the mean geodesic angle (degrees) of the ``seeds`` rotations to their
  chordal mean (for symmetric categories, the angle of the NOCS y axes to their mean axis, the
  NOCS protocol's rule: the yaw of a can is not a pose);
- translation spread: the mean distance (cm) of the translations to their mean;
- size spread: the mean relative deviation of ``||s||`` from its mean (%);
- unstable at 10°5cm: the object passes the 10°5cm test for some seeds and fails it for
  others (the benchmark's success depends on the sample).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.eval.pose_errors import is_y_symmetric, pose_error

__all__ = ["resampling_spread"]


def _chordal_mean(Rs: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(Rs.sum(0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _rotation_spread(Rs: np.ndarray, symmetric: bool) -> float:
    if symmetric:
        ys = Rs[:, :, 1] / np.linalg.norm(Rs[:, :, 1], axis=1, keepdims=True)
        mean = ys.sum(0) / np.linalg.norm(ys.sum(0))
        return float(np.degrees(np.arccos(np.clip(ys @ mean, -1, 1))).mean())
    M = _chordal_mean(Rs)
    cos = (np.einsum("nij,ij->n", Rs, M) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def resampling_spread(
    data: str | Path, config: str | Path | Mapping[str, Any], *, split: str = "val",
    limit: int | None = 40, seeds: Sequence[int] = tuple(range(10)),
    checkpoint: str | Path | None = None, progress: bool = False,
) -> dict[str, Any]:
    """The spread of every object's pose over ``seeds`` point samples (module docstring).

    Returns:
        ``{"objects": n, "per_category": {cat: {...}}, "all": {...}}`` with, for each group,
        ``rotation_deg`` / ``translation_cm`` / ``size_pct`` (mean over objects of the
        per-object spread), ``rotation_deg_p90`` and ``unstable_10deg5cm_pct``.
    """
    from priorpose.eval.runner import run_dataset

    runs = [run_dataset(data, config, checkpoint, split, limit, progress=progress,
                        attribute_names=("distance",), overrides={"seed": int(s)})
            for s in seeds]
    categories = runs[0].categories
    per_object: dict[tuple[int, int], list[tuple[np.ndarray, bool, str]]] = {}
    for run in runs:
        for f, rec in enumerate(run.records):
            gt_of = run.attributes["pred_gt_index"][f]  # type: ignore[index]
            for p, k in enumerate(gt_of):
                cat = categories[int(rec.gt_class_ids[k]) - 1]
                sym = is_y_symmetric(cat, bool(rec.gt_handle_visible[k]))
                r, t = pose_error(rec.pred_sRT[p], rec.gt_sRT[k], symmetric=sym)
                per_object.setdefault((f, int(k)), []).append(
                    (np.asarray(rec.pred_sRT[p], np.float64), r <= 10 and t <= 5, cat))
    rows: dict[str, list[tuple[float, float, float, bool]]] = {}
    for (f, k), got in per_object.items():
        if len(got) != len(seeds):
            continue  # not estimated ok under every seed
        sRT = np.stack([g[0] for g in got])
        s = np.cbrt(np.linalg.det(sRT[:, :3, :3]))
        Rs = sRT[:, :3, :3] / s[:, None, None]
        cat = got[0][2]
        rec = runs[0].records[f]
        sym = is_y_symmetric(cat, bool(rec.gt_handle_visible[k]))
        t = sRT[:, :3, 3]
        ok = [g[1] for g in got]
        rows.setdefault(cat, []).append((
            _rotation_spread(Rs, sym),
            float(np.linalg.norm(t - t.mean(0), axis=1).mean() * 100),
            float(np.abs(s / s.mean() - 1).mean() * 100),  # s = ||size|| (m)
            any(ok) and not all(ok)))

    def summary(group: list[tuple[float, float, float, bool]]) -> dict[str, float]:
        a = np.array(group, dtype=np.float64)
        return {"objects": len(group), "rotation_deg": float(a[:, 0].mean()),
                "rotation_deg_p90": float(np.percentile(a[:, 0], 90)),
                "translation_cm": float(a[:, 1].mean()), "size_pct": float(a[:, 2].mean()),
                "unstable_10deg5cm_pct": float(a[:, 3].mean() * 100)}

    every = [row for group in rows.values() for row in group]
    return {"config": str(config), "split": split, "frames": len(runs[0].records),
            "seeds": list(seeds), "all": summary(every) if every else {},
            "per_category": {c: summary(g) for c, g in sorted(rows.items())}}
