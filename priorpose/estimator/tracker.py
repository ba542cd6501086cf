"""Pose tracking: the poses of one frame are the hypotheses of the next.

A :class:`PoseTracker` wraps a :class:`~priorpose.estimator.PoseEstimator` and is fed the
frames of one camera in order (``for item in source: tracker.update(item.frame)``). Per frame:

1. **Hypotheses.** Each live track predicts its pose in the new frame: its world pose seen
   from the camera predicted for the frame (``motion: scene``, below), its last pose
   (``static``, and ``scene`` where the camera is not known) or that pose moved by its last
   frame-to-frame motion (``constant_velocity``), translated by the shift of the median of its
   observed points once its mask in the new frame is known. Its table plane, kept in the
   object's own frame, moves with it.
2. **Masks.** Detections come from the caller, or from the estimator's segmenter every
   ``detect_every`` frames (and on every frame while no track is followed or one is lost). On
   a frame with detections, tracks and detections are associated one to one (Hungarian,
   :func:`scipy.optimize.linear_sum_assignment`): a pair is admissible when their categories
   agree (a detection without one agrees with any), the 2D box of the track's hypothesis (its
   3D box projected) overlaps the detection's box by at least ``min_iou``, and the centre of
   the detection's observed points lies within ``max_centre_distance`` x ``||s||`` (at least
   ``min_centre_distance_m``) of where the track's observed centre moved with the
   hypothesis; the cost is ``(1 - IoU) + distance / gate``. On a frame without detections
   each track found in the previous frame takes the pixels whose depth point lies in its
   hypothesis' 3D box grown by ``box_margin`` (the closest box, in box units, where boxes
   overlap), less those within ``min_height_m`` of the table (its carried plane refitted on
   the window's points outside the hypothesis box,
   :func:`~priorpose.refine.support_plane.refit_plane`).
3. **Tracked objects** (found in the previous frame) are refined from their hypothesis by the
   ``align`` refiner (:mod:`priorpose.refine.align`), without the network: the hypothesis has
   no second rotation estimate, so the yaw search half-width is the tracker's
   ``search_width_deg`` (``n_hypotheses`` yaws across it; 1: the registration alone, which
   follows a small turn by itself), the registration runs at the distances ``icp_distances``
   (one coarse step, then the finest), and the table plane is refitted from the carried one
   (:func:`~priorpose.refine.support_plane.refit_support_plane`) instead of searched for by
   RANSAC (a track with no table of its own carries its nearest neighbour's,
   ``shared_table``); a body of revolution standing on the table whose height the view does
   not cover keeps the bottom of its box on the table (``floor_pin``). The other parameters
   (shape, up snapping, box re-measurement, score) are those of the estimator's own
   ``align`` refiner when it has one.
4. **Re-detection**: a tracked object whose shape score (``extras["refine"]["fit_score_*"]``,
   the score the refiner ranks poses by, without the agreement term) falls below
   ``min_score`` or more than ``max_score_drop`` below the track's running mean, and a track
   found again after it was missed, are estimated by the full estimator (backend and refiner)
   on their mask. For the first kind the tracked pose competes: the higher shape score on the
   same observation (same points, same plane search) wins. A track of the tracker's own
   segmenter (``vote``) whose competing fresh estimate disagrees with it starts a vote: the
   loser is kept as its alternative and the next frame's full estimate decides between the
   two (``vote_frames``). Every ``check_every`` frames the network alone looks at the
   tracks of ``check`` again, and one it disagrees with ``check_count`` times in a row is
   re-estimated the same way.
5. **New objects**: detections no track takes are estimated by the full estimator (with its
   classifier where they have no category) and start new tracks; a detection whose pose is
   not ``ok`` starts none and is returned with ``track_id`` None. A track labelled by the
   classifier is labelled again on segmenter frames and on its ``confirm_frames``, and
   re-estimated as another category the classifier now scores higher (``reclassify``).
6. **Lost tracks**: a track that is looked for (on a frame with detections, or by its own
   mask) and not found is missed; after ``max_missed`` misses in a row it is dropped. Track
   ids count up from 0 and are never reused.

7. **The scene's camera** (``motion: scene``): the objects on a table stay put while the
   camera moves, so the camera's motion is estimated from the tracks themselves. The world
   frame is the camera of the frame the tracker started in (or started again in); each track
   keeps a world pose (``Track.world_rotation``, ``world_centre``). After a frame, the camera
   ``p_cam = A p_world + b`` is the rigid least-squares fit
   (:func:`~priorpose.geometry.umeyama`) of the found tracks' world centres onto their pose
   translations in the frame (model centres, not observed points: the median of a surface of
   revolution's points leans toward the camera and turns with it), each track's table normal
   entering as a point ``_NORMAL_LEVER_M`` above its centre (so two objects fix the camera).
   A track more than ``scene_max_residual_m`` off the fit is an outlier (an object that was
   moved: the one whose removal leaves the smallest largest residual, while three or more
   remain; with two, both): it starts its world pose again from the camera. A frame without
   a fit (fewer than two anchored tracks, or an inconsistent pair) predicts its camera, for up
   to ``_MAX_COAST`` frames, after which the world starts again from the frame's camera (one
   object alone: the hypotheses are then exactly ``static``'s). The camera of the next frame
   is predicted at constant velocity from the last two. A track's world centre is the mean of
   its world centres; its world rotation is its refined rotation seen from the *predicted*
   camera its hypothesis was made with, so a turn the registration cannot see (a mug's body
   about its axis) keeps its world yaw instead of its camera-frame yaw, without the camera
   estimate's noise random-walking it (after a full estimate: seen from the estimated
   camera). :attr:`PoseTracker.scene` says what the last frame did.

Each returned pose carries ``extras["track"]``: ``id``, ``mode`` (one of
:data:`TRACK_MODES`), ``age`` (frames since the track started) and ``fit_score``.

Convention: poses as everywhere (``p_cam = ||s|| R p_nocs + t``, OpenCV camera frame, m). The
tracker assumes one camera with fixed intrinsics (:meth:`PoseTracker.reset` for another) and
objects that stay put or move smoothly; the camera may move.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from priorpose.backends.base import ObservationBatch
from priorpose.checks import check_known_keys
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame, mask_window
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.pose_error import pose_error
from priorpose.core.reconstruction import Reconstruction
from priorpose.core.symmetry import is_y_symmetric
from priorpose.errors import ConfigError, InvalidInputError, TrackingError
from priorpose.estimator.estimator import PoseEstimator, _plausible, _pose_problem
from priorpose.geometry.similarity import umeyama
from priorpose.observation import ObjectObservation
from priorpose.refine.align import AlignConfig, AlignRefiner
from priorpose.refine.support_plane import (
    TABLE_HEIGHT_M,
    SupportPlane,
    estimate_support_plane,
    plane_inlier_distance,
    refit_plane,
)

__all__ = ["TrackerConfig", "Track", "TrackedObject", "PoseTracker", "TRACK_MODES",
           "pixel_box_iou"]

#: How a returned pose was obtained: ``"new"`` (a detection that started a track: full
#: estimator), ``"tracked"`` (refined from the track's hypothesis), ``"redetected"`` (full
#: estimator on a track's mask, after its score dropped or it was lost), ``"untracked"`` (a
#: detection whose pose is not ok: no track).
TRACK_MODES = ("new", "tracked", "redetected", "untracked")

_MOTIONS = ("constant_velocity", "scene", "static")
_SIZES = ("track", "frame")
_CONFIRMERS = ("auto", "network", "estimator")
#: which tracks a rule applies to (``vote``, ``check``): ``auto`` = those of the tracker's own
#: segmenter (``Track.segmented``)
_TRACK_SETS = ("auto", "all", "none")
#: ``motion: scene``: a track's table normal enters the camera fit as a second point this far
#: (m) above its centre (docs/tracking.md: without it two objects cannot fix the camera)
_NORMAL_LEVER_M = 0.2
#: ``motion: scene``: frames in a row the camera may be predicted without an estimate before
#: the world starts again from the camera of the frame
_MAX_COAST = 3


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`PoseTracker` (the module docstring says where each acts).

    Attributes:
        detect_every: without detections from the caller, run the estimator's segmenter on
            every ``detect_every``-th frame (1: every frame); between, tracked objects take
            the pixels of their hypothesis' box. New objects are found at most this many
            frames late.
        min_iou: association: the smallest 2D box IoU of a track's hypothesis and a detection.
        max_centre_distance: association: the largest distance between a track's predicted
            observed centre and a detection's, a fraction of ``||s||`` ...
        min_centre_distance_m: ... but at least this (m).
        search_width_deg: half-width of the yaw search of a tracked object (degrees).
        n_hypotheses: yaws across ``+-search_width_deg`` (1: the registration from the
            hypothesis alone; odd numbers include the hypothesis' own yaw).
        icp_distances: coarse-to-fine registration distances of a tracked object (shape units,
            as :class:`~priorpose.refine.align.AlignConfig`'s): the refiner's coarsest and
            finest, without the steps between (chosen on val, docs/tracking.md).
        measure_height: re-measure the height of a tracked body of revolution (bottle, can,
            bowl) and its centre along its axis from the observed points
            (:class:`~priorpose.refine.align.AlignConfig`'s ``measure_revolution_height``);
            off, it keeps the first estimate's (chosen on val, docs/tracking.md).
        floor_pin: with ``measure_height``, a tracked body of revolution standing on its table
            whose height the view does not cover (a bottle whose top is out of the image) keeps
            the bottom of its box on the table (:class:`~priorpose.refine.align.AlignConfig`'s
            ``floor_pin``); off, its position along its axis is the registration's, which
            slides along the body from frame to frame (session 15, docs/tracking.md).
        shared_table: a tracked object with no table of its own (its foot hidden behind
            another object when its track started, so no plane was found touching it) takes
            the table of the nearest track that has one, carried into the frame by that
            track's hypothesis, as the prediction its table refit starts from, where its own
            hypothesis centre lies above that table by at most its box diagonal (the refit
            keeps it only where its own surroundings hold that plane; one table under the
            scene); off, its pose is not held upright by a table and its tilt drifts (session
            16, docs/tracking.md).
        min_score: re-detect a tracked object whose shape score is below this ...
        max_score_drop: ... or more than this below its running mean.
        score_momentum: weight of the past in that running mean (exponential, in [0, 1)).
        max_missed: drop a track after it was looked for and not found this many times in a
            row.
        box_margin: a tracked object's own mask: its hypothesis box grown by this fraction of
            its size on each side ...
        box_margin_m: ... plus this (m) ...
        min_height_m: ... without the pixels less than this above the table (m).
        motion: ``"scene"`` (the hypothesis is the track's world pose seen from the camera
            predicted from the tracked objects' motion: module docstring, step 7; static where
            the camera is not known), ``"static"`` (the last pose, moved as the observed
            points moved) or ``"constant_velocity"`` (the last pose moved by the last
            frame-to-frame motion first); docs/tracking.md has the measurements.
        check_every: every ``check_every``-th frame the backend alone (the network, without
            the refiner) re-estimates the tracked objects of ``check``, and one whose rotation
            it puts more than ``check_max_deg`` from the tracked pose at ``check_count`` checks
            in a row is re-estimated by the full estimator, whose pose competes with the
            tracked one as a confirmation's does (``check_score_margin``, or a vote: below; a
            single disagreement is as often the network's own error, a flip of one frame, as
            the track's): the shape registration cannot see an object
            turn about a near-symmetry axis (a mug's body) and would keep its yaw while the
            camera moves round it; 0: no checks (the default: with the segmenter and the
            votes, ``check_every: 5`` fixed one val sequence and broke two others, 18 val
            sequences of 30 frames at 640x480 3.3° -> 3.9°; docs/tracking.md, session 15).
        check: which tracks are checked: ``"all"`` (the default, as before session 15),
            ``"auto"`` (only those started from the tracker's own segmenter's masks, as
            ``vote``: with ground-truth masks ``check_every: 5`` changed the val rows by less
            than 0.01 cm and 0.01° at their cost, docs/tracking.md, session 15) or
            ``"none"``.
        check_max_deg: the disagreement (degrees; between the y axes for y-symmetric
            categories) that counts.
        check_count: disagreements in a row that trigger the re-estimate.
        check_score_margin: that re-estimate replaces the tracked pose unless the tracked pose's
            shape score is higher by more than this (a flip the network keeps making scores
            clearly lower; a turn about a near-symmetry axis scores about the same).
        confirm_frames: on the first ``confirm_frames`` frames after a full estimate (a new
            track, a re-detection) the backend alone re-checks the object on every frame, and
            one disagreement (``check_max_deg``) re-estimates it the same way: a flip the full
            estimate made in one frame (a camera turned by 180°) is not carried on, since the
            shape registration keeps whatever pose it starts from; 0: no confirmation.
        confirm_with: who confirms: ``"network"`` (the backend alone, above),
            ``"estimator"`` (the full estimator, backend and refiner, on every young track:
            a fresh pose within ``check_max_deg`` of the tracked one confirms it and the
            tracked pose stays; one further off competes as a re-estimate does), or
            ``"auto"``: the estimator for tracks started from the tracker's own segmenter's
            masks (``update(frame)`` without detections), the network for tracks started
            from the caller's detections. A first estimate on a segmenter mask is wrong more
            often, and the backend alone, run on the track's own mask (which follows the
            possibly wrong box), tends to repeat it; the estimator's search does not. With a
            detector's masks the backend's check suffices, and a full re-estimate brings in
            its own single-frame errors (docs/tracking.md, measured). The estimator costs
            one full estimate per young track and frame: on the test benchmark with the
            segmenter, ``auto`` is more accurate (8.31° against 9.07°) but 1.85x faster than
            independent predictions against ``network``'s 2.06x, hence not the default.
        vote_frames: a full estimate that competes with the tracked pose (a confirmation,
            a check, a score drop) and disagrees with it by more than ``check_max_deg`` does
            not settle it on the shape score alone: the better-scoring of the two is returned
            and the other kept as the track's alternative (it moves with the track), and on
            each of the next ``vote_frames`` frames the full estimator estimates the object
            again: the pose that estimate agrees with wins (two estimates out of three); the
            alternative is dropped when it agrees with neither after ``vote_frames`` frames.
            0: the shape score decides at once (docs/tracking.md, session 14, measured).
        vote: which tracks vote: ``"auto"`` (those started from the tracker's own
            segmenter's masks, ``update(frame)`` without detections: a re-estimate on such a
            mask is right more often than the tracked pose that scores higher; with a
            detector's masks the tracked pose is, and a vote brings in the fresh estimate's
            single-frame errors), ``"all"`` or ``"none"``.
        reclassify: the estimator's classifier labels the masks of the tracks it labelled
            again, on the frames the tracker's own segmenter runs and on a track's
            ``confirm_frames``; one it labels as another category with a higher score than
            the label the track has (the highest the classifier gave it) is re-estimated as
            that category (an object split by the first segmentation, or seen badly, gets a
            wrong label that independent predictions, labelled anew each frame, do not keep;
            docs/tracking.md, session 14). Tracks of the caller's detections keep their
            categories.
        smoothing: weight of the hypothesis in the returned pose of a tracked object (rotation
            by slerp, translation linearly); 0 returns the refined pose as it is.
        size: ``"track"``: a tracked object's size is the mean of its sizes since its last
            full estimate (an object keeps its size; the refiner re-measures it per frame);
            ``"frame"``: the frame's own measurement.
        scene_max_residual_m: ``motion: scene``: a track whose centre is more than this (m)
            off the camera fit of the others moved, and is re-anchored.
    """

    detect_every: int = 5
    min_iou: float = 0.1
    max_centre_distance: float = 0.5
    min_centre_distance_m: float = 0.03
    search_width_deg: float = 10.0
    n_hypotheses: int = 1
    icp_distances: tuple[float, ...] = (0.08, 0.02)
    measure_height: bool = True
    floor_pin: bool = True
    shared_table: bool = True
    min_score: float = 0.1
    max_score_drop: float = 0.2
    score_momentum: float = 0.7
    max_missed: int = 3
    box_margin: float = 0.1
    box_margin_m: float = 0.01
    min_height_m: float = TABLE_HEIGHT_M
    motion: str = "scene"
    check_every: int = 0
    check: str = "all"
    check_max_deg: float = 15.0
    check_count: int = 2
    check_score_margin: float = 0.05
    confirm_frames: int = 1
    confirm_with: str = "network"
    vote_frames: int = 1
    vote: str = "auto"
    reclassify: bool = True
    smoothing: float = 0.0
    size: str = "track"
    scene_max_residual_m: float = 0.02

    def __post_init__(self) -> None:
        for key in ("detect_every", "n_hypotheses", "max_missed", "check_count"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"tracker {key} must be an integer >= 1, got {v!r}")
        for key in ("min_iou", "max_centre_distance", "min_centre_distance_m",
                    "search_width_deg", "max_score_drop", "box_margin", "box_margin_m",
                    "min_height_m", "check_max_deg", "check_score_margin",
                    "scene_max_residual_m"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ConfigError(f"tracker {key} must be a number >= 0, got {v!r}")
        if isinstance(self.min_score, bool) or not isinstance(self.min_score, (int, float)):
            raise ConfigError(f"tracker min_score must be a number, got {self.min_score!r}")
        if not self.min_iou <= 1.0:
            raise ConfigError(f"tracker min_iou must be in [0, 1], got {self.min_iou}")
        for key in ("smoothing", "score_momentum"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
                raise ConfigError(f"tracker {key} must be in [0, 1), got {v!r}")
        for key in ("check_every", "confirm_frames", "vote_frames"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ConfigError(f"tracker {key} must be an integer >= 0, got {v!r}")
        if self.motion not in _MOTIONS:
            raise ConfigError(f"tracker motion {self.motion!r} is not valid. Valid: "
                              f"{list(_MOTIONS)}")
        if self.confirm_with not in _CONFIRMERS:
            raise ConfigError(f"tracker confirm_with {self.confirm_with!r} is not valid. "
                              f"Valid: {list(_CONFIRMERS)}")
        for key in ("vote", "check"):
            if getattr(self, key) not in _TRACK_SETS:
                raise ConfigError(f"tracker {key} {getattr(self, key)!r} is not valid. Valid: "
                                  f"{list(_TRACK_SETS)}")
        if self.size not in _SIZES:
            raise ConfigError(f"tracker size {self.size!r} is not valid. Valid: {list(_SIZES)}")
        d = self.icp_distances
        if isinstance(d, (str, int, float)) or len(d) < 1 or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not x > 0 for x in d):
            raise ConfigError(f"tracker icp_distances must be a list of positive distances, "
                              f"got {d!r}")
        object.__setattr__(self, "icp_distances", tuple(float(x) for x in d))
        for key in ("reclassify", "measure_height", "floor_pin", "shared_table"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise ConfigError(f"tracker {key} must be true or false, got "
                                  f"{getattr(self, key)!r}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | TrackerConfig) -> TrackerConfig:
        """Validate a mapping; unknown keys raise :class:`ConfigError` listing the valid ones."""
        if isinstance(d, TrackerConfig):
            return d
        if not isinstance(d, Mapping):
            raise ConfigError(f"a tracker config must be a mapping, got {type(d).__name__}")
        check_known_keys(d, [f.name for f in dataclasses.fields(cls)], where="tracker config")
        return cls(**d)


@dataclass(eq=False)
class Track:
    """One followed object (the tracker's state: read it, do not change it).

    Attributes:
        id: the track id (0, 1, ... in order of creation; never reused).
        category: the category, set when the track starts (and by ``reclassify``).
        pose: the last pose (camera frame of the frame it was last found in).
        previous: the pose of the frame before that, when the track was tracked there too
            (the constant-velocity model's motion is between the two); else None.
        points_centre: ``(3,)`` median of its last observed points (camera frame, m).
        plane: the table it stands on, in its own metric frame (``p_cam = R p + t`` of
            ``pose``), or None.
        reference_score: the running mean of its shape scores.
        sizes: the sizes (m) since its last full estimate, one per frame.
        reconstruction: the backend's reconstruction from its last full estimate (its points
            are in the track's NOCS frame, so they follow the pose), or None.
        start_frame: the tracker frame it started in; ``last_frame``: where it was last found;
            ``estimated_frame``: where it was last estimated by the full estimator.
        missed: looked for and not found this many times in a row.
        disagreements: network checks in a row that put it elsewhere (``check_every``).
        segmented: it started from a mask of the tracker's own segmenter (not a detection
            the caller gave).
        alternative: ``vote_frames``: ``(R_rel (3, 3), t_rel (3,))`` the pose a confirming
            estimate disagreed on, in the frame of ``pose`` (``R = R_pose R_rel``, ``t =
            t_pose + R_pose t_rel``), while the vote goes on; else None.
        votes: frames the vote has gone on.
        category_score: the highest score the estimator's classifier gave ``category`` for
            this track (``reclassify``); None for a category the caller gave.
        world_rotation: ``motion: scene``: ``(3, 3)`` its rotation in the world frame (NOCS
            to world; the world is the camera frame the scene estimate started in), or None
            while it has no world pose.
        world_centre: ``(3,)`` its centre (pose translation) in the world frame (m), the mean
            of ``world_samples`` frames' since it was anchored, or None.
    """

    id: int
    category: str
    pose: ObjectPose
    previous: ObjectPose | None
    points_centre: np.ndarray
    plane: SupportPlane | None
    reference_score: float | None
    sizes: list[np.ndarray]
    reconstruction: Reconstruction | None
    start_frame: int
    last_frame: int
    estimated_frame: int
    missed: int = 0
    disagreements: int = 0
    segmented: bool = False
    alternative: tuple[np.ndarray, np.ndarray] | None = None
    votes: int = 0
    category_score: float | None = None
    world_rotation: np.ndarray | None = None
    world_centre: np.ndarray | None = None
    world_samples: int = 0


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


def _fit_score(pose: ObjectPose) -> float | None:
    """The ``align`` refiner's shape score of ``pose`` on its observation, or None."""
    info = pose.extras.get("refine")
    if not pose.ok or not isinstance(info, dict):
        return None
    v = info.get("fit_score_after" if info.get("accepted") else "fit_score_before")
    return float(v) if isinstance(v, (int, float)) and np.isfinite(v) else None


def _box_and_centre(frame: RGBDFrame, mask: np.ndarray, max_pixels: int = 2000
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(4,)`` the mask's inclusive box and ``(3,)`` the median of its valid depth points
    (camera, m; None without any)."""
    window = mask_window(mask)
    if window is None:
        return np.zeros(4), None
    ys, xs = np.nonzero(mask[window])  # the full mask's nonzero, in the same order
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


def _projected_box(frame: RGBDFrame, pose: ObjectPose) -> np.ndarray | None:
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


def _plane_in_object(plane: SupportPlane | None, pose: ObjectPose) -> SupportPlane | None:
    """A camera-frame plane in the pose's own metric frame (``p_obj = R^T (p_cam - t)``)."""
    if plane is None:
        return None
    R = pose.rotation
    return plane.moved(R.T, -R.T @ pose.translation)


def _table_normal(tr: Track) -> np.ndarray | None:
    """``(3,)`` the unit normal of the table under ``tr`` in its pose's camera frame, or None."""
    return None if tr.plane is None else tr.pose.rotation @ tr.plane.normal


def _rigid4(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = A, b
    return T


def _start_world(tr: Track, A: np.ndarray, b: np.ndarray) -> None:
    """``tr``'s world pose from its pose in the camera ``(A, b)`` (``p_cam = A p_world + b``)."""
    tr.world_rotation = A.T @ tr.pose.rotation
    tr.world_centre = A.T @ (tr.pose.translation - b)
    tr.world_samples = 1


def _clear_world(tr: Track) -> None:
    tr.world_rotation = tr.world_centre = None
    tr.world_samples = 0


@dataclass
class _Job:
    """A track to estimate in this frame: its mask and where it came from."""

    track: Track
    mask: np.ndarray
    detection: int | None
    score: float
    plane: SupportPlane | None = None  # the plane its own mask was cut with
    centre: np.ndarray | None = None  # the median of the mask's depth points (camera, m)
    _observation: Any = dataclasses.field(default=None, repr=False)
    _observed: bool = False

    def observation(self, estimator: PoseEstimator, frame: RGBDFrame
                    ) -> ObjectObservation | None:
        """The estimator's observation of the mask (None: too few depth points), made once
        per frame (it depends on the mask alone, not on the category)."""
        if not self._observed:
            self._observation = estimator.observe(frame, Detection(self.mask))
            self._observed = True
        return self._observation


class PoseTracker:
    """Follows the objects of a frame sequence; see the module docstring.

    Args:
        estimator: the estimator of new objects and re-detections (its segmenter gives the
            detections when :meth:`update` gets none; its ``align`` refiner's parameters are
            the tracked objects' refinement's).
        config: a :class:`TrackerConfig`, a mapping of its fields, or None (defaults).
        **overrides: fields of :class:`TrackerConfig` that replace the config's.

    Raises:
        InvalidInputError: ``estimator`` is not a :class:`PoseEstimator`.
        ConfigError: an unknown or invalid tracker parameter.

    >>> tracker = PoseTracker(PoseEstimator.from_config(), detect_every=5)  # doctest: +SKIP
    >>> for item in source:                                                # doctest: +SKIP
    ...     for obj in tracker.update(item.frame):
    ...         print(obj.track_id, obj.mode, obj.pose.translation)
    """

    def __init__(self, estimator: PoseEstimator,
                 config: TrackerConfig | Mapping[str, Any] | None = None, **overrides: Any):
        if not isinstance(estimator, PoseEstimator):
            raise InvalidInputError(
                f"PoseTracker needs a PoseEstimator, got {type(estimator).__name__}")
        base = TrackerConfig() if config is None else TrackerConfig.from_dict(config)
        self.config = TrackerConfig.from_dict({**dataclasses.asdict(base), **overrides}) \
            if overrides else base
        self.estimator = estimator
        own = estimator.refiner.config if isinstance(estimator.refiner, AlignRefiner) \
            else AlignConfig()
        cfg = self.config
        #: the refiner of tracked objects: the estimator's ``align`` parameters with the
        #: tracker's local search
        self.refiner = AlignRefiner(dataclasses.replace(
            own, default_width_deg=cfg.search_width_deg,
            min_width_deg=min(own.min_width_deg, cfg.search_width_deg),
            full_circle_deg=max(own.full_circle_deg, cfg.search_width_deg + 1.0),
            n_local=cfg.n_hypotheses, icp_distances=cfg.icp_distances,
            measure_revolution_height=cfg.measure_height, floor_pin=cfg.floor_pin),
            seed=estimator.config.seed)
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new sequence, or another camera); ids start again at 0."""
        self.tracks: list[Track] = []
        #: the number of the last frame :meth:`update` took (0 for the first)
        self.frame_index = -1
        self._next_id = 0
        self._intrinsics = None
        self._last_detect = -(10**9)
        #: wall times (ms) of the last :meth:`update`: ``segment``, ``track`` (association,
        #: own masks and the refinement of tracked objects), ``estimate`` (the full estimator
        #: on new and re-detected objects), ``total``
        self.timings_ms: dict[str, float] = {}
        #: ``motion: scene``: ``{frame: (A (3, 3), b (3,))}``, the last frames' camera poses
        #: relative to the world (``p_cam = A p_world + b``), estimated or predicted
        self._cameras: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._predicted: tuple[np.ndarray, np.ndarray] | None = None  # this frame's camera
        self._scene_hyps: set[int] = set()  # tracks whose hypothesis the scene gave
        self._world_normal: np.ndarray | None = None  # the table's normal (world)
        self._world_normals = 0
        self._coasting = 0
        #: ``motion: scene``: the last :meth:`update`'s camera: ``camera`` (``(4, 4)``
        #: ``T_cam_from_world``; None where no track was found), ``estimated`` (fitted to
        #: ``objects`` tracks' centres, not predicted), ``outliers`` (ids of the tracks off the
        #: fit: moved objects, re-anchored), ``coasting`` (frames in a row predicted),
        #: ``new_world`` (the world started again from this camera); empty for other motions
        self.scene: dict[str, Any] = {}

    # -- the frame loop ---------------------------------------------------------------------

    def update(self, frame: RGBDFrame, detections: Sequence[Detection] | None = None
               ) -> list[TrackedObject]:
        """Track the objects into ``frame``.

        Args:
            frame: the next frame of the sequence.
            detections: this frame's detections (categories optional: the estimator's
                classifier labels new ones); None runs the estimator's segmenter every
                ``detect_every`` frames and follows tracked objects by their own masks
                between.

        Returns:
            The objects found in this frame, by track id, then the detections that started
            no track (``track_id`` None, pose not ok).

        Raises:
            InvalidInputError: ``frame`` is not an RGBDFrame, a detection is malformed, or no
                detections were given and the estimator has no segmenter.
            TrackingError: the frame's camera is not the one the tracks were made in.
        """
        t_start = time.perf_counter()
        dets = self._check(frame, detections)
        self.frame_index += 1
        cfg = self.config
        timings = {"segment": 0.0, "track": 0.0, "estimate": 0.0}
        live = list(self.tracks)
        if cfg.motion == "scene":
            self._predicted = self._predict_camera()
            self._scene_hyps = {tr.id for tr in live if self._scene_hypothesis(tr)}
        hyps = {tr.id: self._hypothesis(tr) for tr in live}

        segmented = dets is None  # this frame's detections, if any, are the segmenter's
        if dets is None and (not live or any(tr.missed for tr in live)
                             or self.frame_index - self._last_detect >= cfg.detect_every):
            t = time.perf_counter()
            dets = list(self.estimator.segmenter.segment(frame))  # type: ignore[union-attr]
            timings["segment"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        jobs: list[_Job] = []
        new: list[int] = []
        if dets is not None:
            self._last_detect = self.frame_index
            matched, new, centres = self._associate(frame, live, hyps, dets)
            for tr in live:
                if tr.id in matched:
                    k = matched[tr.id]
                    jobs.append(_Job(tr, dets[k].mask, k, dets[k].score, centre=centres[k]))
                else:
                    tr.missed += 1
        else:
            followed = [tr for tr in live if tr.missed == 0]
            own = self._own_masks(frame, followed, hyps)
            for tr in followed:
                if tr.id in own:
                    mask, plane, centre = own[tr.id]
                    jobs.append(_Job(tr, mask, None, 1.0, plane, centre))
                else:
                    tr.missed += 1
        relabeled = self._reclassify(frame, jobs, dets is not None) if segmented \
            and cfg.reclassify else {}
        for job in jobs:  # the hypothesis moves as the observed points moved
            tr = job.track
            if job.centre is not None and tr.last_frame == self.frame_index - 1:
                hyp = hyps[tr.id]
                shift = job.centre - (tr.points_centre + hyp.translation - tr.pose.translation)
                hyps[tr.id] = hyp.replace(translation=hyp.translation + shift)

        results: list[TrackedObject] = []
        tracked = [j for j in jobs if j.track.last_frame == self.frame_index - 1
                   and j.track.id not in relabeled]
        # (job, its tracked pose where its score dropped or the network disagreed, None where
        # it was lost or has a new category; how much higher the tracked pose must score to
        # be kept; why)
        redetect: list[tuple[_Job, ObjectPose | None, float, str]] = [
            (j, None, 0.0, "category" if j.track.id in relabeled else "lost") for j in jobs
            if j.track.last_frame != self.frame_index - 1 or j.track.id in relabeled]
        if tracked:
            refined, centres, batch, items = self._refine_tracked(frame, tracked, hyps)
            check_frame = cfg.check_every > 0 and self.frame_index % cfg.check_every == 0
            checks = [check_frame and self._applies(cfg.check, j.track) for j in tracked]
            young = [self._young(j.track) for j in tracked]
            voting = [j.track.alternative is not None for j in tracked]
            by_est = [v or (y and self._confirm_by_estimator(j.track))
                      for v, y, j in zip(voting, young, tracked)]
            young = [y or v for y, v in zip(young, voting)]
            by_net = [y and not e for y, e in zip(young, by_est)]
            asked = [c or n for c, n in zip(checks, by_net)]
            disagree = (self._disagrees(batch, items, refined, asked) if any(asked)
                        else [False] * len(tracked))
            for job, pose, centre, off, confirm, full, check in zip(
                    tracked, refined, centres, disagree, young, by_est, checks):
                fit, ref = _fit_score(pose), job.track.reference_score
                if check:
                    job.track.disagreements = job.track.disagreements + 1 if off else 0
                if full:
                    # the full estimator looks again; resolved below (kept where it agrees)
                    redetect.append((job, pose if pose.ok else None, cfg.check_score_margin,
                                     "confirm"))
                elif (confirm and off) or (
                        check and job.track.disagreements >= cfg.check_count):
                    # a fresh full estimate the network does not confirm, or a tracked pose it
                    # keeps turning elsewhere: a fresh estimate competes with it
                    job.track.disagreements = 0
                    redetect.append((job, pose if pose.ok else None, cfg.check_score_margin,
                                     "confirm" if confirm and off else "check"))
                elif fit is None or fit < cfg.min_score or (
                        ref is not None and fit < ref - cfg.max_score_drop):
                    redetect.append((job, pose if pose.ok else None, 0.0, "score"))
                else:
                    results.append(self._accept(job, pose, "tracked", frame, hyps, centre))
        timings["track"] = 1e3 * (time.perf_counter() - t)

        t = time.perf_counter()
        if redetect:
            poses = self.estimator.predict(frame, [Detection(j.mask, j.track.category, j.score)
                                                   for j, _, _, _ in redetect])
            for (job, tracked_pose, margin, reason), pose in zip(redetect, poses):
                mode = "redetected"
                a = _fit_score(pose) if pose.ok else None
                b = None if tracked_pose is None else _fit_score(tracked_pose)
                loser = None
                if tracked_pose is not None:  # the better of the two on this observation
                    keep = b is not None and (a is None or b > a + margin)
                    if self._votes(job.track) or (reason == "confirm"
                                                  and self._confirm_by_estimator(job.track)):
                        # a fresh pose without a shape score cannot outvote the tracked one
                        keep, loser = self._vote(job.track, pose if a is not None else None,
                                                 tracked_pose, keep, reason)
                    if keep:
                        pose, mode = tracked_pose, "tracked"
                if pose.ok:
                    results.append(self._accept(job, pose, mode, frame, hyps, None,
                                                {"reason": reason, "fresh_score": a,
                                                 "tracked_score": b}))
                    self._keep_alternative(job.track, loser)
                else:
                    if reason == "category":  # not found as the new category: as it was
                        tr = job.track
                        tr.category, tr.category_score, tr.reconstruction = \
                            relabeled[tr.id]
                    job.track.missed += 1
        if new:
            assert dets is not None
            labeled = self.estimator.classify(frame, [dets[k] for k in new]) if any(
                dets[k].category is None for k in new) else [(dets[k], None) for k in new]
            poses = self.estimator.predict(frame, [d for d, _ in labeled])
            for k, pose, (_, label_score) in zip(new, poses, labeled):
                if pose.ok:
                    tr = self._start(pose, dets[k].mask, frame)
                    tr.segmented = segmented
                    tr.category_score = label_score
                    results.append(self._output(tr, pose, dets[k].mask, k, dets[k].score,
                                                "new"))
                else:
                    results.append(TrackedObject(None, pose, dets[k].mask, k, "untracked",
                                                 dets[k].score))
        timings["estimate"] = 1e3 * (time.perf_counter() - t)
        self.tracks = [tr for tr in self.tracks if tr.missed < cfg.max_missed]
        if cfg.motion == "scene":
            self._update_scene({r.track_id: r.mode for r in results if r.track_id is not None})
        results.sort(key=lambda r: (r.track_id is None, r.track_id or 0, r.detection or 0))
        timings["total"] = 1e3 * (time.perf_counter() - t_start)
        self.timings_ms = timings
        return results

    # -- steps ------------------------------------------------------------------------------


    def _reclassify(self, frame: RGBDFrame, jobs: list[_Job], detected: bool
                    ) -> dict[int, tuple[str, float | None, Reconstruction | None]]:
        """``reclassify``: label again the masks of the tracks the classifier labelled (all on a
        frame the segmenter ran, ``detected``; else those in their ``confirm_frames``); the
        ids of those it now labels as another category with a higher score (their category
        and score changed here) with their old category, score and reconstruction (restored
        if the estimate as the new category fails), the others' highest score kept. Only
        tracks of the tracker's own segmenter (``Track.segmented``) are labelled again."""
        todo = [j for j in jobs if j.track.segmented and j.track.category_score is not None
                and (detected or (j.track.last_frame == self.frame_index - 1
                                  and self._young(j.track)))]
        out: dict[int, tuple[str, float | None, Reconstruction | None]] = {}
        if not todo or self.estimator.classifier is None:
            return out
        labels = self.estimator.classify(frame, [Detection(j.mask) for j in todo],
                                         [j.observation(self.estimator, frame) for j in todo])
        for job, (det, score) in zip(todo, labels):
            tr = job.track
            if score is None or det.category is None:
                continue
            assert tr.category_score is not None
            if det.category == tr.category:
                tr.category_score = max(tr.category_score, score)
            elif score > tr.category_score and det.category in self.estimator.priors:
                out[tr.id] = (tr.category, tr.category_score, tr.reconstruction)
                tr.category, tr.category_score = det.category, score
                tr.alternative, tr.votes, tr.reconstruction = None, 0, None
                tr.disagreements = 0
                _clear_world(tr)  # its world pose was the other category's box
        return out

    def _young(self, tr: Track) -> bool:
        """Whether ``tr`` is in its ``confirm_frames`` (after a full estimate)."""
        return 0 < self.frame_index - tr.estimated_frame <= self.config.confirm_frames

    def _vote(self, tr: Track, fresh: ObjectPose | None, tracked: ObjectPose, keep: bool,
              reason: str) -> tuple[bool, ObjectPose | None]:
        """A full estimate ``fresh`` that competes with the tracked pose: ``(keep the tracked
        pose, the pose to keep as the alternative or None)``. ``keep`` is the shape score's
        verdict, which stands where the two agree (a confirmation then keeps the tracked
        pose) and where the vote is off or over."""
        cfg = self.config
        sym = is_y_symmetric(tr.category)
        if fresh is None or pose_error(fresh, tracked, sym).rotation_deg <= cfg.check_max_deg:
            return keep or reason == "confirm", None  # no disagreement to vote on
        alt = self._alternative_pose(tr, tracked)
        if alt is not None and pose_error(fresh, alt, sym).rotation_deg <= cfg.check_max_deg:
            return False, None  # the alternative had it right: two estimates agree
        if not self._votes(tr) or tr.votes >= cfg.vote_frames:
            return keep, None
        if alt is not None:  # the vote goes on with the same alternative
            return keep, alt
        return keep, fresh if keep else tracked

    def _alternative_pose(self, tr: Track, tracked: ObjectPose) -> ObjectPose | None:
        """The track's alternative moved with its tracked pose in this frame, or None."""
        if tr.alternative is None:
            return None
        R_rel, t_rel = tr.alternative
        R = tracked.rotation
        return tracked.replace(rotation=R @ R_rel, translation=tracked.translation + R @ t_rel)

    def _keep_alternative(self, tr: Track, loser: ObjectPose | None) -> None:
        """After a re-estimate that competed with the tracked pose: keep ``loser`` as the
        alternative of ``tr``'s (accepted) pose while the vote goes on, else end it."""
        if loser is None:
            tr.alternative, tr.votes = None, 0
            return
        R = tr.pose.rotation
        tr.alternative = (R.T @ loser.rotation, R.T @ (loser.translation - tr.pose.translation))
        tr.votes += 1

    @staticmethod
    def _applies(which: str, tr: Track) -> bool:
        """Whether a rule for the tracks ``which`` (one of :data:`_TRACK_SETS`) takes ``tr``:
        ``auto`` takes the tracks of the tracker's own segmenter."""
        return which == "all" or (which == "auto" and tr.segmented)

    def _votes(self, tr: Track) -> bool:
        """Whether a disagreeing re-estimate of ``tr`` starts a vote (``vote``)."""
        return self.config.vote_frames > 0 and self._applies(self.config.vote, tr)

    def _confirm_by_estimator(self, tr: Track) -> bool:
        """Whether the full estimator (not the backend alone) confirms ``tr`` when young."""
        which = {"estimator": "all", "auto": "auto"}.get(self.config.confirm_with, "none")
        return self._applies(which, tr)

    def _check(self, frame: Any, detections: Sequence[Detection] | None
               ) -> list[Detection] | None:
        if not isinstance(frame, RGBDFrame):
            raise InvalidInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        if self._intrinsics is not None and frame.intrinsics != self._intrinsics:
            raise TrackingError(
                f"the frame's camera {frame.intrinsics} is not the one the tracks were made "
                f"in ({self._intrinsics}); call tracker.reset() when the camera changes")
        dets = None
        if detections is None:
            if self.estimator.segmenter is None:
                raise InvalidInputError(
                    "update() got no detections and the estimator has no segmenter; pass "
                    "detections or build the estimator with `segmenter: tabletop`")
        else:
            if isinstance(detections, Detection):
                raise InvalidInputError("detections must be a list of Detection, got one "
                                        "Detection: pass [detection]")
            dets = list(detections)
            for i, det in enumerate(dets):
                if not isinstance(det, Detection):
                    raise InvalidInputError(
                        f"detections[{i}] must be a Detection, got {type(det).__name__}")
                if det.mask.shape != frame.depth.shape:
                    raise InvalidInputError(f"detections[{i}].mask is {det.mask.shape} but "
                                            f"the frame is {frame.depth.shape}")
        self._intrinsics = frame.intrinsics
        return dets

    def _hypothesis(self, tr: Track) -> ObjectPose:
        """The track's predicted pose in the new frame (``motion``: its world pose seen from
        the predicted camera, constant velocity, or static)."""
        R, t = tr.pose.rotation, tr.pose.translation
        if self._scene_hypothesis(tr):
            assert self._predicted is not None and tr.world_rotation is not None
            A, b = self._predicted
            R, t = A @ tr.world_rotation, A @ tr.world_centre + b
        elif self.config.motion == "constant_velocity" and tr.previous is not None:
            dR = R @ tr.previous.rotation.T
            dt = t - dR @ tr.previous.translation
            R, t = dR @ R, dR @ t + dt
        size = np.mean(tr.sizes, axis=0) if self.config.size == "track" else tr.pose.size
        return ObjectPose(tr.category, R, t, size, tr.pose.score,
                          reconstruction=tr.reconstruction)

    def _associate(self, frame: RGBDFrame, live: list[Track], hyps: dict[int, ObjectPose],
                   detections: list[Detection]
                   ) -> tuple[dict[int, int], list[int], list[np.ndarray | None]]:
        """``({track id: detection index}, unmatched detection indices, each detection's
        observed centre)``."""
        cfg = self.config
        found = [_box_and_centre(frame, d.mask) if d.box is None else
                 (d.box, _box_and_centre(frame, d.mask)[1]) for d in detections]
        big = 1e6
        cost = np.full((len(live), len(detections)), big)
        for i, tr in enumerate(live):
            hyp = hyps[tr.id]
            hbox = _projected_box(frame, hyp)
            if hbox is None:
                continue
            # the observed surface is the object's front: compare observed centres, the
            # track's moved as its hypothesis moved
            centre = tr.points_centre + (hyp.translation - tr.pose.translation)
            gate = max(cfg.min_centre_distance_m, cfg.max_centre_distance * hyp.scale)
            for k, det in enumerate(detections):
                box, dcentre = found[k]
                if dcentre is None or (det.category is not None and det.category != tr.category):
                    continue
                iou = pixel_box_iou(hbox, box)
                dist = float(np.linalg.norm(dcentre - centre))
                if iou >= cfg.min_iou and dist <= gate:
                    cost[i, k] = (1.0 - iou) + dist / gate
        matched: dict[int, int] = {}
        if live and detections:
            from scipy.optimize import linear_sum_assignment  # ~1 s to import: when needed

            rows, cols = linear_sum_assignment(cost)
            matched = {live[i].id: int(k) for i, k in zip(rows, cols) if cost[i, k] < big}
        taken = set(matched.values())
        return (matched, [k for k in range(len(detections)) if k not in taken],
                [c for _, c in found])

    def _own_masks(self, frame: RGBDFrame, tracks: list[Track], hyps: dict[int, ObjectPose]
                   ) -> dict[int, tuple[np.ndarray, SupportPlane | None, np.ndarray]]:
        """``{track id: (mask, table plane, observed centre)}`` for the tracks whose grown
        hypothesis box holds enough depth pixels above the table (module docstring, step 2)."""
        cfg = self.config
        K = frame.intrinsics
        wins: dict[int, tuple[int, int, int, int]] = {}
        norms: dict[int, np.ndarray] = {}
        points: dict[int, np.ndarray] = {}
        around: dict[int, np.ndarray] = {}
        for i, tr in enumerate(tracks):
            hyp = hyps[tr.id]
            grown = hyp.size * (1 + 2 * cfg.box_margin) + 2 * cfg.box_margin_m
            box = _projected_box(frame, hyp.replace(size=grown))
            if box is None:
                continue
            x0, y0, x1, y1 = (int(v) for v in box)
            x1, y1 = x1 + 1, y1 + 1
            d = frame.depth[y0:y1, x0:x1].astype(np.float32)
            valid = np.isfinite(d) & (d > 0)
            d = np.where(valid, d, np.float32(0))
            u = (np.arange(x0, x1, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
            v = (np.arange(y0, y1, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
            xyz = (u[None, :] * d, v[:, None] * d, d)  # camera frame, m, (h, w) each
            # box units along each canonical axis: 1 on the hypothesis box's faces; where grown
            # boxes overlap, a pixel goes to the box it lies deeper inside
            R, t = hyp.rotation.astype(np.float32), hyp.translation.astype(np.float32)
            limit = (grown / np.maximum(hyp.size, 1e-4)).astype(np.float32)
            half = np.maximum(hyp.size / 2, 1e-4).astype(np.float32)
            norm = np.zeros(d.shape, dtype=np.float32)
            inside = valid
            for k in range(3):
                a = np.abs((xyz[0] - t[0]) * R[0, k] + (xyz[1] - t[1]) * R[1, k]
                           + (xyz[2] - t[2]) * R[2, k]) / half[k]
                inside = inside & (a <= limit[k])
                np.maximum(norm, a, out=norm)
            norms[i] = np.where(inside, norm, np.float32(np.inf))
            wins[i], points[i] = (x0, y0, x1, y1), np.stack(xyz, -1)
            around[i] = valid & (norm > 1)  # outside the object's box: table candidates
        owned = {i: np.isfinite(n) for i, n in norms.items()}
        for i in norms:
            for j in norms:
                if j == i:
                    continue
                (a0, b0, a1, b1), (c0, d0, c1, d1) = wins[i], wins[j]
                X0, Y0, X1, Y1 = max(a0, c0), max(b0, d0), min(a1, c1), min(b1, d1)
                if X0 >= X1 or Y0 >= Y1:
                    continue
                ni = norms[i][Y0 - b0:Y1 - b0, X0 - a0:X1 - a0]
                nj = norms[j][Y0 - d0:Y1 - d0, X0 - c0:X1 - c0]
                lose = (nj < ni) | ((nj == ni) & (j < i) & np.isfinite(ni))
                owned[i][Y0 - b0:Y1 - b0, X0 - a0:X1 - a0] &= ~lose
        out: dict[int, tuple[np.ndarray, SupportPlane | None, np.ndarray]] = {}
        min_points, seed = self.estimator.config.min_points, self.estimator.config.seed
        for i, own in owned.items():
            tr, hyp = tracks[i], hyps[tracks[i].id]
            pts = points[i]
            plane = self._table_in_window(pts[around[i]], tr, hyps)
            x0, y0, x1, y1 = wins[i]
            mask = np.zeros((frame.height, frame.width), dtype=bool)
            if plane is None and int(own.sum()) >= min_points:  # no carried table: search
                mask[y0:y1, x0:x1] = own
                plane = estimate_support_plane(frame, mask, pts[own], seed=seed)
            if plane is not None:
                own = own & (plane.height(pts) >= cfg.min_height_m)
            if int(own.sum()) < min_points:
                continue
            mask[y0:y1, x0:x1] = own
            out[tr.id] = (mask, plane, np.median(pts[own], axis=0))
        return out

    def _carried_plane(self, tr: Track, hyps: dict[int, ObjectPose]) -> SupportPlane | None:
        """The table under ``tr`` predicted in this frame (camera frame): its own plane moved
        by its hypothesis (``hyps``: by track id); without one (``shared_table``) the plane
        of the track nearest to it (last centres) among those found in the previous frame
        with a plane, moved by that track's hypothesis, where ``tr``'s hypothesis centre lies
        above it by at most its box diagonal (an object standing on it, its foot hidden; not
        one held above it or standing on something else); else None."""
        hyp = hyps[tr.id]
        if tr.plane is not None:
            return tr.plane.moved(hyp.rotation, hyp.translation)
        if not self.config.shared_table:
            return None
        others = [o for o in self.tracks if o is not tr and o.plane is not None
                  and o.last_frame == self.frame_index - 1 and o.id in hyps]
        if not others:
            return None
        near = min(others, key=lambda o: float(np.linalg.norm(o.pose.translation
                                                               - tr.pose.translation)))
        h = hyps[near.id]
        plane = near.plane.moved(h.rotation, h.translation)
        above = float(plane.height(hyp.translation[None])[0])
        return plane if 0.0 < above <= float(np.linalg.norm(hyp.size)) else None

    def _table_in_window(self, pts: np.ndarray, tr: Track, hyps: dict[int, ObjectPose]
                         ) -> SupportPlane | None:
        """The table under a track, refitted from its carried plane
        (:meth:`_carried_plane`) on ``(N, 3)`` points of its window outside its hypothesis
        box (the table around it), or None."""
        carried = self._carried_plane(tr, hyps)
        if carried is None:
            return None
        hyp = hyps[tr.id]
        reach = 0.02
        near = pts[np.abs(pts @ carried.normal + carried.offset) < 2 * reach]
        return refit_plane(near, carried, plane_inlier_distance(float(hyp.translation[2])),
                           capture_m=reach, seed=self.estimator.config.seed)

    def _refine_tracked(self, frame: RGBDFrame, jobs: list[_Job], hyps: dict[int, ObjectPose]
                        ) -> tuple[list[ObjectPose], list[np.ndarray | None],
                                   ObservationBatch | None, list[int]]:
        """The hypotheses of ``jobs`` refined on their masks (not-ok poses where the mask has
        too few points), the median of each one's observed points, and the batch of the
        observed ones with their job indices (None, [] when none was observed)."""
        est = self.estimator
        poses: list[ObjectPose] = []
        centres: list[np.ndarray | None] = []
        batch_items: list[int] = []
        dets, obs = [], []
        for j, job in enumerate(jobs):
            det = Detection(job.mask, job.track.category, job.score)
            o = job.observation(est, frame)
            poses.append(ObjectPose.failure(job.track.category, PoseStatus.TOO_FEW_POINTS,
                                            "too few depth points in the track's mask"))
            centres.append(None if o is None else np.median(o.points, axis=0))
            if o is not None:
                batch_items.append(j)
                dets.append(det)
                obs.append(o)
        if not batch_items:
            return poses, centres, None, []
        cats = [jobs[j].track.category for j in batch_items]
        batch = ObservationBatch(frame, dets, obs, cats, [est.priors[c] for c in cats])
        planes = []
        for j in batch_items:
            job = jobs[j]
            planes.append(job.plane or self._carried_plane(job.track, hyps))
        inputs = [hyps[jobs[j].track.id] for j in batch_items]
        try:
            refined = self.refiner.refine(batch, [p.copy() for p in inputs], planes)
        except Exception as e:  # the align refiner keeps its input itself; belt and braces
            refined = [p.replace(extras={**p.extras, "refine_error": f"{type(e).__name__}: {e}"})
                       for p in inputs]
        for n, j in enumerate(batch_items):
            pose = refined[n]
            if not isinstance(pose, ObjectPose) or _pose_problem(pose) is not None:
                pose = inputs[n].replace(extras={**inputs[n].extras,
                                                 "refine_error": "invalid refined pose"})
            poses[j] = _plausible(pose, batch.priors[n])
        return poses, centres, batch, batch_items

    def _disagrees(self, batch: ObservationBatch | None, items: list[int],
                   poses: list[ObjectPose], only: list[bool] | None = None) -> list[bool]:
        """Per job: the backend alone, on the observations the refinement used (``batch``, of
        jobs ``items``), puts its object more than ``check_max_deg`` from its refined pose
        (False where either pose is not ok or the backend fails); ``only``: check just the
        jobs marked True (None: all)."""
        out = [False] * len(poses)
        keep = [n for n, j in enumerate(items) if poses[j].ok and (only is None or only[j])]
        if batch is None or not keep:
            return out
        sub = batch.subset(keep)
        try:
            network = self.estimator._run_backend(sub)
        except Exception:  # no second opinion this frame; the tracked poses stand
            return out
        for q, n, cat in zip(network, keep, sub.categories):
            j = items[n]
            if q.ok:
                e = pose_error(q, poses[j], is_y_symmetric(cat))
                out[j] = bool(e.rotation_deg > self.config.check_max_deg)
        return out

    # -- motion: scene ----------------------------------------------------------------------

    def _scene_hypothesis(self, tr: Track) -> bool:
        """Whether ``tr``'s hypothesis is its world pose seen from the predicted camera."""
        return (self.config.motion == "scene" and self._predicted is not None
                and tr.world_rotation is not None and tr.world_centre is not None)

    def _predict_camera(self) -> tuple[np.ndarray, np.ndarray] | None:
        """This frame's camera ``(A, b)`` (``p_cam = A p_world + b``): the previous frame's
        moved by the motion between the two frames before (constant velocity; the previous
        frame's alone when the one before has none), or None when the previous frame has
        none."""
        t = self.frame_index - 1
        if t not in self._cameras:
            return None
        A, b = self._cameras[t]
        if t - 1 not in self._cameras:
            return A, b
        A0, b0 = self._cameras[t - 1]
        o, o0 = -A.T @ b, -A0.T @ b0  # the camera centres (world, m)
        A1 = (A @ A0.T) @ A
        return A1, -A1 @ (2 * o - o0)

    def _fit_camera(self, tracks: list[Track]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(A, b, residuals (N,) m)``: the camera mapping the tracks' world centres onto
        their centres in this frame (rigid least squares, :func:`~priorpose.geometry.umeyama`;
        each track's table normal adds a point ``_NORMAL_LEVER_M`` above its centre), or None
        for fewer than two tracks or centres on one line (the turn about it is not seen)."""
        if len(tracks) < 2:
            return None
        W = np.array([tr.world_centre for tr in tracks])
        C = np.array([tr.pose.translation for tr in tracks])
        src, dst = [W], [C]
        if self._world_normal is not None:
            for tr, w, c in zip(tracks, W, C):
                n = _table_normal(tr)
                if n is not None:
                    src.append((w + _NORMAL_LEVER_M * self._world_normal)[None])
                    dst.append((c + _NORMAL_LEVER_M * n)[None])
        src_a, dst_a = np.concatenate(src), np.concatenate(dst)
        if len(src_a) < 3 or np.linalg.svd(src_a - src_a.mean(0), compute_uv=False)[1] < 0.01:
            return None
        fit = umeyama(src_a, dst_a, with_scale=False)
        return fit.R, fit.t, np.linalg.norm(W @ fit.R.T + fit.t - C, axis=1)

    def _estimate_camera(self, tracks: list[Track]
                         ) -> tuple[tuple[np.ndarray, np.ndarray] | None, list[Track],
                                    list[Track]]:
        """``(camera or None, inliers, outliers)``: :meth:`_fit_camera` on ``tracks``; while
        a centre is more than ``scene_max_residual_m`` off the fit, the track whose removal
        leaves the smallest largest residual is an outlier (an object that moved). Where no
        consistent fit of two or more tracks is left, every track is an outlier; where the fit
        is not defined (fewer than two tracks, one line), none is."""
        gate = self.config.scene_max_residual_m
        keep: list[Track] = list(tracks)
        out: list[Track] = []
        fit = self._fit_camera(keep)
        if fit is None:
            return None, [], []
        while float(fit[2].max()) > gate:
            best: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
            if len(keep) > 2:
                for j in range(len(keep)):
                    f = self._fit_camera(keep[:j] + keep[j + 1:])
                    if f is not None and (best is None or f[2].max() < best[1][2].max()):
                        best = (j, f)
            if best is None:
                return None, [], out + keep
            out.append(keep.pop(best[0]))
            fit = best[1]
        return (fit[0], fit[1]), keep, out

    def _update_scene(self, modes: dict[int, str]) -> None:
        """``motion: scene``, after a frame: estimate its camera from the tracks found in it,
        then update their world poses (``modes``: how each track's pose was obtained).

        Sets :attr:`scene`: ``camera`` (``(4, 4)`` ``T_cam_from_world`` of this frame, or None
        where nothing was found), ``estimated`` (fitted on ``objects`` tracks, not predicted),
        ``outliers`` (the ids of tracks that did not fit: moved objects, re-anchored),
        ``coasting`` (frames in a row predicted), ``new_world`` (the world started again
        from this camera)."""
        t = self.frame_index
        found = [tr for tr in self.tracks if tr.last_frame == t]
        info: dict[str, Any] = {"camera": None, "estimated": False, "objects": 0,
                                "outliers": [], "coasting": 0, "new_world": False}
        self.scene = info
        cam: tuple[np.ndarray, np.ndarray] | None = None
        inliers: list[Track] = []
        if self._cameras:
            anchored = [tr for tr in found if tr.world_centre is not None]
            cam, inliers, outliers = self._estimate_camera(anchored)
            info["outliers"] = sorted(tr.id for tr in outliers)
            for tr in outliers:  # it moved: it starts again from this frame's camera
                _clear_world(tr)
        estimated = cam is not None
        if estimated:
            self._coasting = 0
        elif self._predicted is not None and self._coasting < _MAX_COAST and self._cameras:
            cam = self._predicted  # no estimate: the camera goes on as it went
            self._coasting += 1
            for tr in found:  # ... and each found track starts again from it
                _clear_world(tr)
        elif found:  # a new world: this camera
            for tr in self.tracks:
                _clear_world(tr)
            self._cameras.clear()
            self._coasting = 0
            self._world_normal, self._world_normals = None, 0
            cam = (np.eye(3), np.zeros(3))
            info["new_world"] = True
        else:
            self._cameras.clear()
            return
        A, b = cam
        self._cameras = {f: c for f, c in self._cameras.items() if f >= t - 1}
        self._cameras[t] = cam
        info.update(camera=_rigid4(A, b), estimated=estimated, objects=len(inliers),
                    coasting=self._coasting)
        if estimated or info["new_world"]:
            for tr in inliers + [tr for tr in found if tr.world_centre is None]:
                self._add_world_normal(A.T @ n if (n := _table_normal(tr)) is not None
                                       else None)
        for tr in inliers:
            self._world_update(tr, A, b, modes.get(tr.id, "tracked"))
        for tr in found:
            if tr.world_centre is None:
                _start_world(tr, A, b)

    def _add_world_normal(self, n: np.ndarray | None) -> None:
        """Average a track's table normal (world frame) into the world's."""
        if n is None:
            return
        if self._world_normal is not None and n @ self._world_normal < 0:
            n = -n
        total = n + (0.0 if self._world_normal is None
                     else self._world_normals * self._world_normal)
        self._world_normals += 1
        self._world_normal = total / np.linalg.norm(total)

    def _world_update(self, tr: Track, A: np.ndarray, b: np.ndarray, mode: str) -> None:
        """Add this frame's pose of ``tr`` (estimated camera ``(A, b)``) to its world pose:
        the centre is the mean of its world centres; the rotation is the refined rotation
        seen from the camera its hypothesis was made with (what the registration changed,
        without the camera estimate's noise, which would random-walk a yaw the registration
        cannot see), or from ``A`` after a full estimate."""
        assert tr.world_centre is not None
        tr.world_samples += 1
        c = A.T @ (tr.pose.translation - b)
        tr.world_centre = tr.world_centre + (c - tr.world_centre) / tr.world_samples
        if mode == "tracked" and tr.id in self._scene_hyps and self._predicted is not None:
            tr.world_rotation = self._predicted[0].T @ tr.pose.rotation
        else:
            tr.world_rotation = A.T @ tr.pose.rotation

    def _accept(self, job: _Job, pose: ObjectPose, mode: str, frame: RGBDFrame,
                hyps: dict[int, ObjectPose], centre: np.ndarray | None,
                reestimate: dict[str, Any] | None = None) -> TrackedObject:
        """Update the job's track with its pose of this frame and return it as a result
        (``reestimate``: why the full estimator ran for it and the two shape scores)."""
        cfg, tr = self.config, job.track
        fit = _fit_score(pose)
        if fit is not None:
            tr.reference_score = fit if tr.reference_score is None or mode != "tracked" else (
                cfg.score_momentum * tr.reference_score + (1 - cfg.score_momentum) * fit)
        hyp = hyps[tr.id]
        if mode == "tracked":
            tr.sizes.append(pose.size.copy())
            size = np.mean(tr.sizes, axis=0) if cfg.size == "track" else pose.size
        else:  # a full estimate: the size and the reconstruction start again from it
            tr.estimated_frame = self.frame_index
            tr.sizes = [pose.size.copy()]
            size = pose.size
            tr.reconstruction = pose.reconstruction
        R, t = pose.rotation, pose.translation
        if mode == "tracked" and cfg.smoothing > 0:
            a = cfg.smoothing
            R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([R, hyp.rotation])))(
                [a]).as_matrix()[0]
            t = (1 - a) * t + a * hyp.translation
        pose = pose.replace(rotation=R, translation=t, size=size)
        consecutive = tr.last_frame == self.frame_index - 1
        tr.previous = tr.pose if consecutive and mode == "tracked" else None
        tr.pose = pose
        tr.plane = _plane_in_object(pose.extras.get("support_plane"), pose) or tr.plane
        if centre is None:
            centre = _box_and_centre(frame, job.mask)[1]
        if centre is not None:
            tr.points_centre = centre
        tr.last_frame = self.frame_index
        tr.missed = 0
        return self._output(tr, pose, job.mask, job.detection, job.score, mode, reestimate)

    def _start(self, pose: ObjectPose, mask: np.ndarray, frame: RGBDFrame) -> Track:
        centre = _box_and_centre(frame, mask)[1]
        tr = Track(self._next_id, pose.category, pose, None,
                   pose.translation.copy() if centre is None else centre,
                   _plane_in_object(pose.extras.get("support_plane"), pose), _fit_score(pose),
                   [pose.size.copy()], pose.reconstruction,
                   self.frame_index, self.frame_index, self.frame_index)
        self._next_id += 1
        self.tracks.append(tr)
        return tr

    def _output(self, tr: Track, pose: ObjectPose, mask: np.ndarray, k: int | None,
                score: float, mode: str, reestimate: dict[str, Any] | None = None
                ) -> TrackedObject:
        info = {"id": tr.id, "mode": mode, "age": self.frame_index - tr.start_frame,
                "fit_score": _fit_score(pose), "reestimate": reestimate}
        pose = pose.replace(extras={**pose.extras, "track": info})
        return TrackedObject(tr.id, pose, mask, k, mode, float(score))
