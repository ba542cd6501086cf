"""What the tracker keeps per object (:class:`Track`) and returns (:class:`TrackedObject`),
and the small geometric helpers of its steps.

Convention: poses as everywhere (``p_cam = ||s|| R p_nocs + t``, OpenCV camera frame, m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame, mask_window
from priorpose.core.pose import ObjectPose
from priorpose.core.reconstruction import Reconstruction
from priorpose.refine.support_plane import SupportPlane

__all__ = ["Track", "TrackedObject", "TRACK_MODES", "pixel_box_iou"]

#: How a returned pose was obtained: ``"new"`` (a detection that started a track: the full
#: estimator), ``"tracked"`` (the prediction registered, moved toward the fresh hypothesis
#: where the two agreed), ``"fresh"`` (the fresh hypothesis registered: it disagreed with the
#: prediction and scored higher), ``"redetected"`` (the full estimator on the track's mask:
#: found again after a miss, or its score fell below ``redetect_below``), ``"untracked"`` (a
#: detection whose pose is not ok: no track).
TRACK_MODES = ("new", "tracked", "fresh", "redetected", "untracked")


@dataclass(eq=False)
class Track:
    """One followed object (the tracker's state: read it, do not change it).

    Attributes:
        id: the track id (0, 1, ... in order of creation; never reused).
        category: the category (the filtered one where the classifier gave it).
        pose: its pose in the camera frame of the last frame the tracker took (the predicted
            pose on frames it was missed); its size is :attr:`size`.
        previous: its pose in the frame before, where it was found in both (the camera-motion
            fit pairs the two); else None.
        points_centre: ``(3,)`` the median of its last observed points (camera frame of the
            frame it was last found in, moved with :attr:`pose` while missed; m).
        plane: the table it stands on, in its own metric frame (``p_cam = R p + t`` of
            ``pose``), or None.
        size_sum, size_count: the running sum and count of its size observations (m) since
            its last full estimate: that estimate's, the registration's measured sizes (not
            one it kept from the start) and the agreeing fresh hypotheses'; :attr:`size` is
            their mean.
        shape_sum, shape_count: the running sum of its reconstructions' NOCS points
            (``(M, 3)``) over the frames whose fresh hypothesis agreed with it, and how many;
            :attr:`reconstruction` is their mean (None before any).
        score: its last shape score (``fit_score``), or None.
        start_frame: the frame it started in; ``last_frame``: where it was last found;
            ``fresh_frame``: where it last had a fresh hypothesis or a full estimate.
        missed: looked for and not found this many times in a row.
        segmented: it started from a mask of the tracker's own segmenter.
        category_scores: ``{category: summed classifier score}`` over the frames its mask
            was labelled (None for a category the caller gave).
    """

    id: int
    category: str
    pose: ObjectPose
    points_centre: np.ndarray
    plane: SupportPlane | None
    size_sum: np.ndarray
    size_count: int
    start_frame: int
    last_frame: int
    fresh_frame: int
    previous: ObjectPose | None = None
    shape_sum: np.ndarray | None = None
    shape_count: int = 0
    score: float | None = None
    missed: int = 0
    segmented: bool = False
    category_scores: dict[str, float] | None = field(default=None)

    @property
    def size(self) -> np.ndarray:
        """``(3,)`` the mean of its measured sizes (m)."""
        return self.size_sum / max(self.size_count, 1)

    @property
    def reconstruction(self) -> Reconstruction | None:
        """The mean of its agreeing reconstructions (NOCS), or None."""
        if self.shape_sum is None or self.shape_count == 0:
            return None
        return Reconstruction((self.shape_sum / self.shape_count).astype(np.float32),
                              source="track")

    def add_size(self, size: np.ndarray, restart: bool = False) -> None:
        """Add one measured size; ``restart`` (a full estimate) starts the mean again."""
        if restart:
            self.size_sum, self.size_count = np.zeros(3), 0
        self.size_sum = self.size_sum + np.asarray(size, dtype=np.float64)
        self.size_count += 1

    def add_shape(self, rec: Reconstruction | None, restart: bool = False) -> None:
        """Add one reconstruction (NOCS points of the track's frame); ``restart`` (a full
        estimate) starts the mean again. One with another point count restarts it too."""
        if restart:
            self.shape_sum, self.shape_count = None, 0
        if rec is None:
            return
        pts = np.asarray(rec.points_nocs, dtype=np.float64)
        if not np.all(np.isfinite(pts)):
            return
        if self.shape_sum is None or self.shape_sum.shape != pts.shape:
            self.shape_sum, self.shape_count = np.zeros_like(pts), 0
        self.shape_sum = self.shape_sum + pts
        self.shape_count += 1


@dataclass(frozen=True, eq=False)
class TrackedObject:
    """One object of a frame, as :meth:`PoseTracker.update` returns it.

    Attributes:
        track_id: the track's id; None for a detection whose pose is not ok (no track).
        pose: the pose (``extras["track"]`` says how it was obtained).
        mask: ``(H, W)`` bool, the pixels it was estimated from.
        detection: the index of the detection in this frame's detections, or None for a
            tracked object's own mask.
        mode: one of :data:`TRACK_MODES`.
        detection_score: the detection's score (1 for a tracked object's own mask).
    """

    track_id: int | None
    pose: ObjectPose
    mask: np.ndarray
    detection: int | None
    mode: str
    detection_score: float = 1.0

    def box_xyxy(self) -> np.ndarray:
        """``(4,)`` the mask's box ``(x1, y1, x2, y2)`` px, inclusive (zeros for an empty mask)."""
        return Detection(self.mask).bbox()


def pixel_box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two inclusive pixel boxes ``(x1, y1, x2, y2)``.

    >>> pixel_box_iou(np.array([0, 0, 9, 9]), np.array([5, 0, 14, 9]))
    0.3333333333333333
    """
    w = min(a[2], b[2]) - max(a[0], b[0]) + 1
    h = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    area = (a[2] - a[0] + 1) * (a[3] - a[1] + 1) + (b[2] - b[0] + 1) * (b[3] - b[1] + 1)
    return float(inter / (area - inter))


def fit_score(pose: ObjectPose) -> float | None:
    """The ``align`` refiner's shape score of ``pose`` on its observation, or None."""
    info = pose.extras.get("refine")
    if not pose.ok or not isinstance(info, dict):
        return None
    v = info.get("fit_score_after" if info.get("accepted") else "fit_score_before")
    return float(v) if isinstance(v, (int, float)) and np.isfinite(v) else None


def box_and_centre(frame: RGBDFrame, mask: np.ndarray, max_pixels: int = 2000
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(4,)`` the mask's inclusive box and ``(3,)`` the median of its valid depth points
    (camera, m; None without any)."""
    window = mask_window(mask)
    if window is None:
        return np.zeros(4), None
    ys, xs = np.nonzero(mask[window])
    ys, xs = ys + window[0].start, xs + window[1].start
    box = np.array([xs.min(), ys.min(), xs.max(), ys.max()], dtype=np.float64)
    d = frame.depth[ys, xs]
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return box, None
    ys, xs, d = ys[ok], xs[ok], d[ok]
    step = max(1, ys.size // max_pixels)
    pts = frame.intrinsics.backproject(xs[::step], ys[::step], d[::step])
    return box, np.median(pts, axis=0)


def projected_box(frame: RGBDFrame, pose: ObjectPose) -> np.ndarray | None:
    """``(4,)`` the 3D box of ``pose`` projected and clipped to the image, or None when it is
    (partly) behind the camera or outside the image."""
    corners = pose.box_corners_cam()
    if not np.all(corners[:, 2] > 1e-3):
        return None
    uv = frame.intrinsics.project(corners)
    lo = np.maximum(np.floor(uv.min(0)), 0)
    hi = np.minimum(np.ceil(uv.max(0)), [frame.width - 1, frame.height - 1])
    if np.any(hi < lo):
        return None
    return np.array([lo[0], lo[1], hi[0], hi[1]])


def plane_in_object(plane: SupportPlane | None, pose: ObjectPose) -> SupportPlane | None:
    """A camera-frame plane in the pose's own metric frame (``p_obj = R^T (p_cam - t)``)."""
    if plane is None:
        return None
    R = pose.rotation
    return plane.moved(R.T, -R.T @ pose.translation)


def table_normal(tr: Track) -> np.ndarray | None:
    """``(3,)`` the unit normal of the table under ``tr`` in its pose's camera frame, or None."""
    return None if tr.plane is None else tr.pose.rotation @ tr.plane.normal
