"""Per-image evaluation records: ground truth and predictions of one image, NOCS style.

Convention: class ids are 1..K in the order of a class table, by default
:data:`priorpose.core.NOCS_CATEGORIES` (ids 1..6; a dataset of other categories has its own,
:attr:`priorpose.data.nocs_format.FrameRef.categories`); 0 would be background and is never
evaluated; ``sRT`` ``(K, 4, 4)`` map NOCS coordinates to the camera
frame (metres) with the scale folded in (NOCS ``RTs``); ``scales`` ``(K, 3)`` are the box
extents in NOCS units, so that box corners are ``+-scales / 2`` mapped by ``sRT``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from priorpose.core import NOCS_CATEGORIES, ObjectPose
from priorpose.errors import InvalidInputError, ShapeError

__all__ = ["EvalRecord", "category_id", "poses_to_arrays", "scored_predictions"]

_BOTTOM_ROW = np.array([0, 0, 0, 1])


def category_id(category: str, categories: Sequence[str] = NOCS_CATEGORIES) -> int:
    """Class id (1..K) of a category name in the class table ``categories``."""
    if category not in categories:
        raise InvalidInputError(
            f"category {category!r} is not in the class table. Valid: {list(categories)}"
        )
    return list(categories).index(category) + 1


def _float_array(x: object, shape: tuple[int, ...], name: str, image_id: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "f":
        a = a.astype(np.float64)
    if a.size == 0:
        a = a.reshape((0, *shape[1:]))
    if a.ndim != len(shape) or a.shape[1:] != shape[1:] or a.shape[0] != shape[0]:
        raise ShapeError(
            f"image {image_id!r}: {name} must have shape {('K',) + shape[1:]} with K={shape[0]}, "
            f"got {a.shape}"
        )
    return a


def _check_bottom_rows(sRT: np.ndarray, name: str, image_id: str) -> None:
    # The official compute_RT_errors asserts the homogeneous row is exactly [0, 0, 0, 1] and
    # exits otherwise; we refuse such records up front with a typed error instead.
    bad = [k for k in range(len(sRT)) if not np.array_equal(sRT[k, 3, :], _BOTTOM_ROW)]
    if bad:
        raise InvalidInputError(
            f"image {image_id!r}: {name}[{bad[0]}] has bottom row {sRT[bad[0], 3].tolist()}, "
            "expected exactly [0, 0, 0, 1] (the official evaluation aborts on this)"
        )


@dataclass(frozen=True, eq=False)
class EvalRecord:
    """Ground truth and predictions of one image.

    Attributes:
        image_id: a name for the image (used in the per-object CSV).
        gt_class_ids: ``(K,)`` int class ids.
        gt_sRT: ``(K, 4, 4)`` NOCS-to-camera similarities.
        gt_scales: ``(K, 3)`` NOCS-unit extents.
        gt_handle_visible: ``(K,)`` handle visibility (only read for mugs; 0 = hidden).
        pred_class_ids: ``(P,)`` int class ids.
        pred_sRT: ``(P, 4, 4)``.
        pred_scales: ``(P, 3)`` NOCS-unit extents.
        pred_scores: ``(P,)`` confidences.

    Float arrays keep their dtype (NOCS pickles mix float32 and float64; the official code's
    arithmetic depends on it).
    """

    image_id: str
    gt_class_ids: np.ndarray
    gt_sRT: np.ndarray
    gt_scales: np.ndarray
    gt_handle_visible: np.ndarray
    pred_class_ids: np.ndarray
    pred_sRT: np.ndarray
    pred_scales: np.ndarray
    pred_scores: np.ndarray

    def __post_init__(self) -> None:
        iid = self.image_id
        gt_ids = np.asarray(self.gt_class_ids).reshape(-1).astype(np.int32)
        pred_ids = np.asarray(self.pred_class_ids).reshape(-1).astype(np.int32)
        k, p = len(gt_ids), len(pred_ids)
        set_ = object.__setattr__
        set_(self, "gt_class_ids", gt_ids)
        set_(self, "pred_class_ids", pred_ids)
        set_(self, "gt_sRT", _float_array(self.gt_sRT, (k, 4, 4), "gt_sRT", iid))
        set_(self, "gt_scales", _float_array(self.gt_scales, (k, 3), "gt_scales", iid))
        set_(self, "pred_sRT", _float_array(self.pred_sRT, (p, 4, 4), "pred_sRT", iid))
        set_(self, "pred_scales", _float_array(self.pred_scales, (p, 3), "pred_scales", iid))
        set_(self, "pred_scores", _float_array(self.pred_scores, (p,), "pred_scores", iid))
        hv = np.asarray(self.gt_handle_visible).reshape(-1)
        if len(hv) != k:
            raise ShapeError(
                f"image {iid!r}: gt_handle_visible must have K={k} entries, got {len(hv)}"
            )
        set_(self, "gt_handle_visible", hv)
        _check_bottom_rows(self.gt_sRT, "gt_sRT", iid)
        _check_bottom_rows(self.pred_sRT, "pred_sRT", iid)

    @classmethod
    def from_poses(
        cls,
        image_id: str,
        gt: Sequence[ObjectPose],
        pred: Sequence[ObjectPose],
        gt_handle_visible: Sequence[bool] | None = None,
        categories: Sequence[str] = NOCS_CATEGORIES,
    ) -> EvalRecord:
        """Build a record from priorpose poses (metric ``size``; extents = size / ||size||).

        Failed predictions (``status != ok``) are kept, as the peers keep theirs, with their
        identity pose and zero size, so they count as false positives; failures without a
        category of the class table ``categories`` (e.g. ``"unknown"``) cannot be scored and
        are dropped.
        """
        pred = [pred[k] for k in scored_predictions(pred, categories)]
        g_ids, g_sRT, g_ext, _ = poses_to_arrays(gt, categories)
        p_ids, p_sRT, p_ext, p_scores = poses_to_arrays(pred, categories)
        hv = np.ones(len(gt), dtype=np.int32) if gt_handle_visible is None else np.asarray(
            gt_handle_visible, dtype=np.int32
        )
        return cls(image_id, g_ids, g_sRT, g_ext, hv, p_ids, p_sRT, p_ext, p_scores)


def scored_predictions(poses: Sequence[ObjectPose],
                       categories: Sequence[str] = NOCS_CATEGORIES) -> list[int]:
    """Indices of the poses a record keeps as predictions, in order (:meth:`EvalRecord.from_poses`):
    the ok ones and the failures with a category of the class table ``categories``."""
    return [k for k, p in enumerate(poses) if p.ok or p.category in categories]


def poses_to_arrays(
    poses: Sequence[ObjectPose], categories: Sequence[str] = NOCS_CATEGORIES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(class_ids (K,), sRT (K, 4, 4), NOCS extents (K, 3), scores (K,))`` of poses, the
    class ids in the class table ``categories``."""
    ids = np.array([category_id(p.category, categories) for p in poses], dtype=np.int32)
    sRT = np.array([p.sRT for p in poses], dtype=np.float64).reshape(-1, 4, 4)
    ext = np.array(
        [p.size / p.scale if p.scale > 0 else np.zeros(3) for p in poses], dtype=np.float64
    ).reshape(-1, 3)
    scores = np.array([p.score for p in poses], dtype=np.float64)
    return ids, sRT, ext, scores
