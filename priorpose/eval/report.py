"""Reports of an :class:`~priorpose.eval.protocol.EvalResult`: JSON, table, plots, CSV."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from priorpose.eval.protocol import HEADLINE_METRICS, EvalResult

__all__ = ["format_table", "metrics_dict", "write_report", "plot_curves", "write_objects_csv"]


def _num(x: float | None) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), 6)


def metrics_dict(result: EvalResult) -> dict:
    """JSON-ready metrics: headline mAP (%), per-class table, counts and full AP curves (%)."""
    rows = list(result.categories) + ["mean"]
    return {
        "iou_variant": result.iou_variant,
        "mAP": {k: _num(v) for k, v in result.headline().items()},
        "mAP_present_classes": {k: _num(v) for k, v in result.present_mean().items()},
        "present_classes": list(result.present_categories),
        "per_class": {c: {k: _num(v) for k, v in m.items()} for c, m in result.per_class().items()},
        "n_gt": result.n_gt,
        "n_pred": result.n_pred,
        "curves": {
            "iou_thresholds": list(result.iou_thresholds),
            "degree_thresholds": list(result.degree_thresholds[:-1]),
            "shift_thresholds_cm": list(result.shift_thresholds[:-1]),
            "iou_ap": {r: [_num(100 * v) for v in result.iou_ap[i]] for i, r in enumerate(rows)},
            "degree_ap": {
                r: [_num(100 * v) for v in result.pose_ap[i, :-1, -1]] for i, r in enumerate(rows)
            },
            "shift_ap": {
                r: [_num(100 * v) for v in result.pose_ap[i, -1, :-1]] for i, r in enumerate(rows)
            },
        },
        "warnings": list(result.warnings),
    }


def format_table(result: EvalResult, header: str | None = None) -> str:
    """A fixed-width table of the headline metrics (mAP %) per class and two means: the
    official one over the whole class table (a class without GT counts as AP 0) and the one
    over the classes with GT (:meth:`EvalResult.present_mean`). ``header``: lines printed
    above the table (e.g. which masks were used)."""
    label = "official (NOCS quirk)" if result.iou_variant == "official" else "exact AABB"
    names = list(HEADLINE_METRICS)
    n_all, present = len(result.categories), result.present_categories
    mean_all = f"mean (all {n_all})"
    mean_present = f"mean ({len(present)} with GT)"
    w = max(8, len(mean_all) + 1, len(mean_present) + 1, *(len(c) + 1 for c in result.categories))
    head = f"{'class':<{w}}" + "".join(f"{n:>10}" for n in names) + f"{'n_gt':>7}"
    lines = [*(header.splitlines() if header else []),
             f"NOCS mAP (%), 3D IoU: {label}", head, "-" * len(head)]

    def row(name: str, metrics: dict[str, float | None], n: int) -> str:
        cells = "".join("       n/a" if v is None else f"{v:>10.1f}" for v in metrics.values())
        return f"{name:<{w}}{cells}{n:>7}"

    for cat, metrics in result.per_class().items():
        if cat != "mean":
            lines.append(row(cat, metrics, result.n_gt[cat]))
    n_gt = sum(result.n_gt.values())
    lines.append(row(mean_all, result.headline(), n_gt))
    lines.append(row(mean_present, result.present_mean(), n_gt))
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def plot_curves(result: EvalResult, path: str | Path) -> Path:
    """AP vs 3D IoU, vs rotation (any translation) and vs translation (any rotation), one
    curve per class plus the mean, as in the NOCS paper; written as a PNG (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(result.categories) + ["mean"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    deg, cm = np.array(result.degree_thresholds[:-1]), np.array(result.shift_thresholds[:-1])
    panels = [
        (np.array(result.iou_thresholds) * 100, result.iou_ap, f"3D IoU ({result.iou_variant}) %"),
        (deg, result.pose_ap[:, :-1, -1], "rotation error (deg), any translation"),
        (cm, result.pose_ap[:, -1, :-1], "translation error (cm), any rotation"),
    ]
    for ax, (x, ap, xlabel) in zip(axes, panels):
        for i, r in enumerate(rows):
            ax.plot(x, 100 * ap[i], linestyle="--" if r == "mean" else "-", label=r)
        ax.set_xlabel(xlabel)
        ax.set_ylim(0, 100)
        ax.grid(True)
    axes[0].set_ylabel("AP (%)")
    axes[-1].legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_objects_csv(result: EvalResult, path: str | Path) -> Path:
    """Per-object rows: image, class, pred, matched gt, IoU, rot err (deg), trans err (cm),
    score, relative size error."""
    path = Path(path)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", "class", "pred_index", "gt_index", "iou", "rot_err_deg",
                    "trans_err_cm", "score", "size_err_rel"])
        for o in result.objects:
            w.writerow([o.image_id, o.category, o.pred_index, o.gt_index,
                        *("" if math.isnan(v) else f"{v:.6g}"
                          for v in (o.iou, o.rot_error_deg, o.trans_error_cm, o.score,
                                    o.size_error_rel))])
    return path


def write_report(result: EvalResult, out_dir: str | Path, companion: EvalResult | None = None,
                 extra: dict | None = None, header: str | None = None) -> dict[str, Path]:
    """Write ``metrics.json``, ``table.txt``, ``curves.png``, ``objects.csv`` into ``out_dir``.

    Args:
        result: the main evaluation (its IoU variant labels the tables and curves).
        companion: the same records scored with the other IoU variant; its metrics go into
            ``metrics.json`` under ``"iou_<variant>"`` and its table below the main one.
        extra: more JSON-ready entries for ``metrics.json`` (e.g. timings, the masks used).
        header: lines above the main table in ``table.txt`` (:func:`format_table`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out / "metrics.json", "table": out / "table.txt"}
    metrics = metrics_dict(result)
    table = format_table(result, header)
    if companion is not None:
        comp = metrics_dict(companion)
        metrics[f"iou_{companion.iou_variant}"] = {
            "mAP": comp["mAP"], "mAP_present_classes": comp["mAP_present_classes"],
            "per_class": comp["per_class"]}
        table += "\n\n" + format_table(companion)
    metrics.update(extra or {})
    paths["metrics"].write_text(json.dumps(metrics, indent=2))
    paths["table"].write_text(table + "\n")
    paths["curves"] = plot_curves(result, out / "curves.png")
    paths["objects"] = write_objects_csv(result, out / "objects.csv")
    return paths
