"""``priorpose view``: look at results in 3D, in one self-contained offline HTML page.

Sources (:func:`load_view`):

- an evaluation report folder (``priorpose eval --data D --config C --out DIR``): the records
  in ``DIR/results/``, the points in ``DIR/view.npz`` (when written) and the IoU variant in
  ``DIR/metrics.json``;
- a ``priorpose predict`` output folder: ``poses.json`` and ``view.npz``;
- a results pickle, or a folder of them (``priorpose eval --results`` input): boxes only.

The page (:func:`write_view`) holds a 3D view (plotly, its JavaScript embedded: it works
offline) of one image at a time: every object's observed points, its ground-truth box and
axes (dashed), its estimated box and axes (solid) and its shape at the estimated pose, in its
category's colour (:mod:`priorpose.viz.colors`); and a table of the objects, sortable by any
column (largest rotation error first), filtered by category and by failure
(:mod:`priorpose.eval.failures`). Clicking a row shows its image and highlights the object;
clicking an object in the 3D view selects its row.

Rows of an evaluation are the per-object rows of the protocol (a GT object with the
prediction matched to it at 3D IoU 0.1, a missed GT object, a false positive); where the
points say which GT mask a prediction was made from (evaluation with GT masks), a missed GT
object and the unmatched prediction from its mask are shown as one ``unmatched`` row with
their errors.

Plot axes: x right, y forward (the camera's depth), z up, metres: ``(x, z, -y)`` of the
OpenCV camera frame, so the default view looks roughly from the camera.
"""

from __future__ import annotations

import base64
import json
import math
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.core import NOCS_CATEGORIES
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.errors import DatasetError, PriorPoseError
from priorpose.viz.colors import AXIS_COLORS, category_color, hex_color
from priorpose.viz.view_data import ObjectView, read_view_data

__all__ = ["PLOT_FROM_CAM", "ViewPage", "load_view", "render_html", "write_view"]

#: ``(3, 3)`` plot axes (x right, y forward, z up) from the OpenCV camera frame.
PLOT_FROM_CAM = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])

# Box edges as pairs of corner indices of ObjectPose.box_corners_cam (x slowest).
_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
          (0, 4), (1, 5), (2, 6), (3, 7)]

_EVAL_COLUMNS = [
    {"key": "rank", "label": "#", "type": "num", "digits": 0},
    {"key": "image", "label": "image", "type": "str"},
    {"key": "category", "label": "category", "type": "str"},
    {"key": "status", "label": "status", "type": "str"},
    {"key": "rot", "label": "rot err °", "type": "num", "digits": 1},
    {"key": "cm", "label": "trans err cm", "type": "num", "digits": 2},
    {"key": "iou", "label": "IoU", "type": "num", "digits": 3},
    {"key": "size", "label": "size err %", "type": "num", "digits": 1},
    {"key": "score", "label": "score", "type": "num", "digits": 2},
    {"key": "failures", "label": "failures", "type": "str"},
]
_PREDICT_COLUMNS = [
    {"key": "rank", "label": "#", "type": "num", "digits": 0},
    {"key": "mask_id", "label": "mask id", "type": "num", "digits": 0},
    {"key": "category", "label": "category", "type": "str"},
    {"key": "status", "label": "status", "type": "str"},
    {"key": "score", "label": "score", "type": "num", "digits": 2},
    {"key": "depth", "label": "depth m", "type": "num", "digits": 3},
    {"key": "extent", "label": "size m", "type": "str"},
    {"key": "failures", "label": "failures", "type": "str"},
]
_PREDICT_FAILURES = {"failed": "no pose: the estimator's status is not ok (see the message)"}


@dataclass(frozen=True, eq=False)
class ViewPage:
    """What :func:`render_html` turns into a page: JSON-ready ``data`` (documented in
    ``priorpose/assets/viewer/viewer.js``) and the number of rows and images."""

    data: dict[str, Any]

    @property
    def n_rows(self) -> int:
        return len(self.data["rows"])

    @property
    def n_frames(self) -> int:
        return len(self.data["frames"])


def _plot(points_cam: np.ndarray) -> np.ndarray:
    return np.asarray(points_cam, dtype=np.float64).reshape(-1, 3) @ PLOT_FROM_CAM.T


def _round(v: np.ndarray) -> list:
    return [None if not math.isfinite(x) else round(float(x), 4) for x in v]


def _geometry(pose: ObjectPose | None) -> dict[str, Any] | None:
    """The box as one polyline (None between edges) and the axes (half the largest extent),
    in plot coordinates."""
    if pose is None or not pose.ok:
        return None
    c = _plot(pose.box_corners_cam())
    box = np.full((3 * len(_EDGES), 3), np.nan)
    for k, (i, j) in enumerate(_EDGES):
        box[3 * k], box[3 * k + 1] = c[i], c[j]
    half = float(pose.size.max()) / 2
    tips = _plot(pose.translation + (pose.rotation * half).T)
    o = _plot(pose.translation)[0]
    axes = np.array([o, tips[0], [np.nan] * 3, o, tips[1], [np.nan] * 3, o, tips[2]])
    return {"box": [_round(box[:, d]) for d in range(3)],
            "axes": [_round(axes[:, d]) for d in range(3)],
            "center": _round(o)}


def _encode_points(points_cam: np.ndarray | None, limit: int) -> str | None:
    """Base64 of little-endian int16 millimetres ``(N, 3)`` in plot coordinates."""
    if points_cam is None or len(points_cam) == 0:
        return None
    mm = np.clip(np.round(_plot(points_cam[:limit]) * 1000), -32767, 32767).astype("<i2")
    return base64.b64encode(mm.tobytes()).decode("ascii")


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


# ----------------------------------------------------------------------------- evaluations
def _eval_rows(records: list, views: dict[tuple[str, int], ObjectView], iou: str,
               points: int) -> tuple[list[dict], list[dict]]:
    from priorpose.eval import evaluate
    from priorpose.eval.boxes import box_iou, symmetric_box_iou
    from priorpose.eval.failures import object_failures
    from priorpose.eval.pose_errors import is_y_symmetric, pose_error
    from priorpose.eval.protocol import IOU_POSE_THRESHOLD, ObjectResult, size_error_rel
    from priorpose.eval.results_io import result_stem

    with warnings.catch_warnings():  # classes without GT: irrelevant to per-object rows
        warnings.simplefilter("ignore", RuntimeWarning)
        result = evaluate(records, iou=iou, iou_thresholds=(IOU_POSE_THRESHOLD,),  # type: ignore[arg-type]
                          degree_thresholds=(), shift_thresholds=())
    # views are keyed by the runner's image ids; records read back from pickles by file stem
    view_ids = {iid for iid, _ in views}
    view_id = {result_stem(i): i for i in view_ids} | {i: i for i in view_ids}
    by_image: dict[str, list[ObjectResult]] = {}
    for o in result.objects:
        by_image.setdefault(o.image_id, []).append(o)

    frames: list[dict] = []
    rows: list[dict] = []
    for rec in records:
        objs = by_image.get(rec.image_id, [])
        if not objs:
            continue
        vid = view_id.get(rec.image_id, rec.image_id)

        def view(p: int, vid: str = vid) -> ObjectView | None:
            return views.get((vid, p)) if p >= 0 else None

        # pair a missed GT with the unmatched prediction made from its mask
        missed = {o.gt_index: o for o in objs if o.pred_index < 0}
        paired: list[ObjectResult] = []
        used: set[int] = set()
        for o in objs:
            v = view(o.pred_index) if o.gt_index < 0 else None
            if v is None or v.gt_index not in missed or v.gt_index in used:
                paired.append(o)
                continue
            g, p = v.gt_index, o.pred_index
            used.add(g)
            rot = cm = size = ov = float("nan")
            if np.linalg.det(rec.pred_sRT[p][:3, :3]) > 1e-12:
                sym = is_y_symmetric(o.category, rec.gt_handle_visible[g])
                rot, cm = pose_error(rec.pred_sRT[p], rec.gt_sRT[g], sym)
                size = size_error_rel(rec.pred_sRT[p], rec.pred_scales[p], rec.gt_sRT[g],
                                      rec.gt_scales[g])
                fn = symmetric_box_iou if sym else box_iou
                ov = float(fn(rec.pred_sRT[p], rec.gt_sRT[g], rec.pred_scales[p],
                              rec.gt_scales[g], iou))
            paired.append(ObjectResult(o.image_id, o.category, p, g, ov, rot, cm, o.score, size))
        paired = [o for o in paired if not (o.pred_index < 0 and o.gt_index in used)]

        fi = len(frames)
        frames.append({"id": vid, "rows": []})
        for o in paired:
            g, p = o.gt_index, o.pred_index
            gt = ObjectPose.from_sRT(o.category, rec.gt_sRT[g], rec.gt_scales[g]) if g >= 0 else None
            pred = (ObjectPose.from_sRT(o.category, rec.pred_sRT[p], rec.pred_scales[p],
                                        rec.pred_scores[p]) if p >= 0 else None)
            status = ("false_positive" if g < 0 else "missed" if p < 0 else
                      "matched" if o.iou > IOU_POSE_THRESHOLD else "unmatched")
            v = view(p)
            frames[fi]["rows"].append(len(rows))
            rows.append({
                "frame": fi, "image": vid, "category": o.category, "status": status,
                "gt_index": int(g), "pred_index": int(p),
                "rot": _num(o.rot_error_deg), "cm": _num(o.trans_error_cm), "iou": _num(o.iou),
                "size": None if _num(o.size_error_rel) is None else 100 * o.size_error_rel,
                "score": _num(o.score), "failures": object_failures(o),
                "gt": _geometry(gt), "pred": _geometry(pred),
                "points": _encode_points(v.points if v else None, points),
                "shape": _encode_points(v.shape if v else None, points),
                "shape_source": v.shape_source if v else "",
            })
    return frames, rows


def _records_source(path: Path) -> tuple[list, Path | None, str]:
    """``(records, view.npz or None, iou variant)`` of a report folder or results path."""
    from priorpose.eval import read_results

    iou = "official"
    if path.is_dir() and (path / "results").is_dir():
        metrics = path / "metrics.json"
        if metrics.is_file():
            try:
                iou = json.loads(metrics.read_text()).get("iou_variant", iou)
            except (json.JSONDecodeError, AttributeError) as e:
                raise DatasetError(f"{metrics} is not a priorpose metrics.json: {e}") from None
        view = path / "view.npz"
        return read_results(path / "results"), view if view.is_file() else None, iou
    return read_results(path), None, iou


# ----------------------------------------------------------------------------- predictions
def _predict_rows(doc: dict, views: dict[tuple[str, int], ObjectView], points: int,
                  where: Path) -> tuple[list[dict], list[dict]]:
    objects = doc.get("objects")
    if not isinstance(objects, list):
        raise DatasetError(f"{where} has no 'objects' list: not a `priorpose predict` "
                           "poses.json (run priorpose predict again to write the current format)")
    image = str(doc.get("image_id", "predict"))
    rows = []
    for k, o in enumerate(objects):
        try:
            status = PoseStatus(o["status"])
            pose = ObjectPose(o["category"], o["rotation"], o["translation_m"], o["size_m"],
                              float(o.get("score", 1.0)), status, o.get("message", ""))
        except (KeyError, TypeError, ValueError, PriorPoseError) as e:
            raise DatasetError(f"{where}: objects[{k}] is not a valid pose: {e}") from None
        v = views.get((image, k))
        rows.append({
            "frame": 0, "image": image, "category": pose.category, "status": status.value,
            "mask_id": o.get("mask_id"), "score": pose.score, "message": pose.message,
            "depth": float(pose.translation[2]) if pose.ok else None,
            "extent": " × ".join(f"{x:.3f}" for x in pose.size) if pose.ok else "",
            "failures": [] if pose.ok else ["failed"],
            "gt": None, "pred": _geometry(pose),
            "points": _encode_points(v.points if v else None, points),
            "shape": _encode_points(v.shape if v else None, points),
            "shape_source": v.shape_source if v else "",
        })
    return [{"id": image, "rows": list(range(len(rows)))}], rows


# ----------------------------------------------------------------------------- the page
def load_view(source: str | Path, points: int = 256) -> ViewPage:
    """The page data of an evaluation report, a ``predict`` output or results pickles.

    Args:
        source: see the module docstring.
        points: at most this many observed and shape points per object.

    Raises:
        DatasetError: ``source`` is none of those, or its files are malformed.
    """
    path = Path(source)
    if not path.exists():
        raise DatasetError(f"{path} does not exist; pass a `priorpose eval --out` report "
                           "folder, a `priorpose predict --out` folder or results pickles")
    if path.is_dir() and (path / "poses.json").is_file():
        kind = "predict"
        views_path = path / "view.npz"
        views = read_view_data(views_path) if views_path.is_file() else {}
        try:
            doc = json.loads((path / "poses.json").read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path / 'poses.json'} is not valid JSON: {e}") from None
        if not isinstance(doc, dict):
            raise DatasetError(f"{path / 'poses.json'} is an old-format list of poses; run "
                               "priorpose predict again to write the current format")
        frames, rows = _predict_rows(doc, views, points, path / "poses.json")
        columns, failures, sort = _PREDICT_COLUMNS, _PREDICT_FAILURES, {"key": "rank", "desc": False}
        info = {"model": doc.get("estimator", {}).get("model"), "iou_variant": None}
    else:
        if path.is_dir() and not (path / "results").is_dir() and not any(path.glob("*.pkl")):
            raise DatasetError(
                f"{path} holds neither poses.json (a predict output), results/ (an eval report "
                "written with --data and --out) nor results pickles; for a report of `eval "
                "--results DIR`, view DIR itself")
        from priorpose.eval.failures import FAILURES

        kind = "eval"
        records, views_path, iou = _records_source(path)
        views = read_view_data(views_path) if views_path is not None else {}
        frames, rows = _eval_rows(records, views, iou, points)
        columns, failures, sort = _EVAL_COLUMNS, FAILURES, {"key": "rot", "desc": True}
        info = {"model": None, "iou_variant": iou}
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    cats = list(dict.fromkeys([*[c for c in NOCS_CATEGORIES if any(r["category"] == c for r in rows)],
                               *[r["category"] for r in rows]]))
    data = {
        "kind": kind, "source": str(path), "title": f"priorpose view: {path.name or path}",
        "columns": columns, "sort": sort, "failures": failures,
        "categories": {c: hex_color(category_color(c)) for c in cats},
        "axis_colors": [hex_color(c) for c in AXIS_COLORS],
        "has_points": bool(views), "frames": frames, "rows": rows, **info,
    }
    return ViewPage(data)


def _asset(name: str) -> str:
    return (resources.files("priorpose") / "assets" / "viewer" / name).read_text()


def render_html(page: ViewPage) -> str:
    """The self-contained HTML of a page (plotly's JavaScript inlined; nothing is fetched)."""
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:
        raise PriorPoseError("the viewer needs plotly: pip install 'priorpose[view]' "
                             "(or pip install plotly)") from None
    data = json.dumps(page.data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    title = page.data["title"].replace("&", "&amp;").replace("<", "&lt;")
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{title}</title>", f"<style>\n{_asset('viewer.css')}\n</style>", "</head>",
        "<body>", _asset("viewer.html"),
        f'<script id="viewer-data" type="application/json">{data}</script>',
        f"<script>{get_plotlyjs()}</script>", f"<script>\n{_asset('viewer.js')}\n</script>",
        "</body>", "</html>", ""])


def write_view(source: str | Path, out: str | Path, points: int = 256) -> tuple[Path, ViewPage]:
    """Write the page of ``source`` (:func:`load_view`) to ``out``; returns it and its data."""
    page = load_view(source, points)
    if page.n_rows == 0:
        raise DatasetError(f"{source} holds no objects to show")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render_html(page), encoding="utf-8")
    return out, page

