"""The points the 3D viewer shows, saved beside results: ``view.npz``.

Per estimated object (one prediction of one image) two point sets, camera frame, metres:

- ``points``: what the estimator was given, a farthest-point subsample of the detection
  mask's valid depth pixels, back-projected;
- ``shape``: the object's shape placed at the estimated pose: the backend's reconstruction
  (``pose.reconstruction``) or, where it gives none, the category prior stretched to the
  estimated size (:func:`priorpose.refine.icp.model_points_cam`); empty for a failed pose.

File layout (``numpy.savez_compressed``; float16 coordinates: 0.5 mm at 1 m, 1 mm at 2 m), the
objects as ragged arrays::

    format        ()        "priorpose-view/1"
    image_ids     (F,)      str, the images' ids (EvalRecord.image_id before saving)
    frame         (Q,)      int32, each object's index into image_ids
    pred_index    (Q,)      int32, its index among its record's predictions
    gt_index      (Q,)      int32, the GT object whose mask was its detection (-1: not known)
    points_start  (Q + 1,)  int64: object q's rows of points are points_start[q]:points_start[q+1]
    points        (sum, 3)  float16
    shape_start   (Q + 1,)  int64
    shape         (sum, 3)  float16
    shape_source  (Q,)      str: "reconstruction", "prior" or "" (no shape)

With 256 + 256 points an object takes 3 KiB (the SynthNOCS test split, 904 objects: 2.6 MiB).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose
from priorpose.core.prior import CategoryPrior
from priorpose.errors import DatasetError, InvalidInputError

__all__ = ["VIEW_FORMAT", "ObjectView", "object_views", "write_view_data", "read_view_data"]

VIEW_FORMAT = "priorpose-view/1"


@dataclass(frozen=True, eq=False)
class ObjectView:
    """The viewer's points of one prediction.

    Attributes:
        image_id: the image (``EvalRecord.image_id`` of its record).
        pred_index: the prediction's index among the record's predictions.
        gt_index: the record's GT object whose mask was the detection (evaluation with GT
            masks), -1 when not known (a segmenter's masks).
        points: ``(N, 3)`` float32 observed points, camera frame, m.
        shape: ``(M, 3)`` float32 shape at the estimated pose, camera frame, m (M may be 0).
        shape_source: ``"reconstruction"``, ``"prior"`` or ``""``.
    """

    image_id: str
    pred_index: int
    gt_index: int
    points: np.ndarray
    shape: np.ndarray
    shape_source: str


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    from priorpose.geometry.sampling import farthest_point_sampling

    if len(points) > 8 * n:  # FPS on a random superset: even coverage, bounded cost
        points = points[rng.choice(len(points), 8 * n, replace=False)]
    if len(points) <= n:
        return points
    return points[farthest_point_sampling(points, n, seed=int(rng.integers(1 << 31)))]


def object_views(image_id: str, frame: RGBDFrame, masks: Sequence[np.ndarray],
                 poses: Sequence[ObjectPose], priors: Mapping[str, CategoryPrior],
                 pred_indices: Sequence[int | None], gt_indices: Sequence[int] | None = None,
                 n_points: int = 256, seed: int = 0) -> list[ObjectView]:
    """The :class:`ObjectView` of each detection that became a prediction.

    Args:
        image_id: the image's id.
        frame: the RGB-D frame the poses were estimated on.
        masks: ``(H, W)`` bool mask of each detection.
        poses: the estimate of each detection, in the same order.
        priors: category priors (the shape of a backend without reconstruction).
        pred_indices: per detection, its index among the record's predictions, or None for
            one the record drops (:func:`~priorpose.eval.records.scored_predictions`).
        gt_indices: per detection, the GT object whose mask it is (None: not known).
        n_points: points kept per set.
        seed: subsampling seed.
    """
    from priorpose.refine.icp import model_points_cam
    from priorpose.refine.shape_fit import instance_points

    if not (len(masks) == len(poses) == len(pred_indices)):
        raise InvalidInputError(f"{len(masks)} masks, {len(poses)} poses and "
                                f"{len(pred_indices)} prediction indices: expected one of each "
                                "per detection")
    gts = [-1] * len(masks) if gt_indices is None else list(gt_indices)
    rng = np.random.default_rng(seed)
    K = frame.intrinsics
    out = []
    for mask, pose, q, g in zip(masks, poses, pred_indices, gts):
        if q is None:
            continue
        v, u = np.nonzero(np.asarray(mask, dtype=bool) & frame.valid_depth)
        pts = K.backproject(u, v, frame.depth[v, u]) if len(u) else np.zeros((0, 3))
        pts = _subsample(pts, n_points, rng)
        shape, source = np.zeros((0, 3)), ""
        if pose.ok:
            placed = model_points_cam(pose, priors.get(pose.category))
            if placed is not None:
                shape = _subsample(placed, n_points, rng)
                source = "reconstruction" if instance_points(pose) is not None else "prior"
        out.append(ObjectView(image_id, int(q), int(g), pts.astype(np.float32),
                              shape.astype(np.float32), source))
    return out


def _ragged(arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    start = np.zeros(len(arrays) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(a) for a in arrays])
    flat = np.concatenate([np.zeros((0, 3)), *arrays]).astype(np.float16)
    return start, flat


def write_view_data(path: str | Path, views: Iterable[ObjectView]) -> Path:
    """Write ``views`` to ``path`` (``view.npz``, the layout of the module docstring)."""
    views = list(views)
    ids = list(dict.fromkeys(v.image_id for v in views))
    index = {iid: i for i, iid in enumerate(ids)}
    p_start, points = _ragged([v.points for v in views])
    s_start, shape = _ragged([v.shape for v in views])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, format=np.array(VIEW_FORMAT), image_ids=np.array(ids, dtype=str),
        frame=np.array([index[v.image_id] for v in views], dtype=np.int32),
        pred_index=np.array([v.pred_index for v in views], dtype=np.int32),
        gt_index=np.array([v.gt_index for v in views], dtype=np.int32),
        points_start=p_start, points=points, shape_start=s_start, shape=shape,
        shape_source=np.array([v.shape_source for v in views], dtype=str))
    return path


def read_view_data(path: str | Path) -> dict[tuple[str, int], ObjectView]:
    """``{(image_id, pred_index): ObjectView}`` of a ``view.npz``.

    Raises:
        DatasetError: the file is missing or not a priorpose view file.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise DatasetError(f"cannot read the viewer points {path}: {e}") from None
    if str(d.get("format", "")) != VIEW_FORMAT:
        raise DatasetError(f"{path} is not a priorpose view file (format "
                           f"{str(d.get('format', 'missing'))!r}, expected {VIEW_FORMAT!r})")
    out = {}
    ps, ss = d["points_start"], d["shape_start"]
    for q, (f, k, g) in enumerate(zip(d["frame"], d["pred_index"], d["gt_index"])):
        iid = str(d["image_ids"][f])
        out[(iid, int(k))] = ObjectView(
            iid, int(k), int(g), d["points"][ps[q]:ps[q + 1]].astype(np.float32),
            d["shape"][ss[q]:ss[q + 1]].astype(np.float32), str(d["shape_source"][q]))
    return out
