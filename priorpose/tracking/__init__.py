"""Pose tracking as filtering: each frame, the prediction and a fresh estimate compete.

A :class:`PoseTracker` wraps a :class:`~priorpose.estimator.PoseEstimator` and is fed the
frames of one camera in order (``for item in source: tracker.update(item.frame)``). Per frame
(:meth:`PoseTracker.update`):

1. **Prediction.** Each track's last pose moved by the camera's motion between the last two
   frames (``motion: scene``, :mod:`priorpose.tracking.motion`; the last pose itself with
   ``static`` or while no motion is known), with the track's filtered size and shape. Once
   the track's mask in the new frame is known, the prediction follows the shift of the median
   of its observed points.
2. **Masks.** The caller's detections, or the estimator's segmenter every ``detect_every``
   frames (and on every frame while a track is missed or none is followed). Tracks and
   detections are paired one to one (:func:`~priorpose.tracking.association.associate`);
   between segmenter frames a tracked object takes the pixels inside its grown predicted box,
   above its table (:func:`~priorpose.tracking.masks.own_masks`). On a segmenter frame the
   classifier labels the tracks it labelled again and the category is the one with the
   highest summed score over the track.
3. **Two hypotheses.** On every ``fresh_every``-th frame of a track the network (the
   estimator's backend alone) estimates the object afresh on its mask. Where the fresh
   hypothesis agrees with the prediction (``agree_deg``), the prediction is moved
   ``fresh_weight`` of the way to it: a complementary filter whose registration corrects what
   the depth shows and whose fresh hypotheses correct what it does not (a body's turn about
   its near-symmetry axis) without their single-frame noise. Where they disagree, both are
   registered and the higher shape score wins (mode ``fresh`` when the fresh one does).
4. **Registration.** The start is registered on the mask by the estimator's ``align``
   machinery (:class:`~priorpose.refine.align.AlignRefiner` with one start and its coarsest
   and finest distances, the carried table refitted instead of searched for); the shape score
   it ranks by is the one the two hypotheses compete on. A body of revolution has its height
   measured and, where the view does not cover it, its foot pinned to the table.
5. **Filtered size and shape.** The returned size is the mean of the track's size
   observations since its last full estimate: that estimate's, each registration's measured
   size (not one the registration kept from its start: a body of revolution whose height the
   view does not cover keeps the start's, the track's own mean, which would lock the mean
   in) and each agreeing fresh hypothesis's; the reconstruction the mean of the agreeing
   fresh hypotheses' (their NOCS points turned into the track's frame).
6. **Re-detection.** A track found again after a miss, one relabelled, and one whose shape
   score falls below ``redetect_below`` are estimated by the full estimator (backend and
   refiner) on their mask; for the last, the better-scoring of the two is kept.
7. **New and lost objects.** Detections no track takes are estimated by the full estimator
   (with its classifier where they have no category) and start tracks; one whose pose is not
   ok is returned with ``track_id`` None. A track not found keeps its id and its predicted
   pose for up to ``max_missed`` frames in a row and is then dropped. Ids count up from 0 and
   are never reused.

Each returned pose carries ``extras["track"]``: ``id``, ``mode`` (one of
:data:`TRACK_MODES`), ``age`` (frames since the track started), ``fit_score``, ``fresh``
(None, or the frame's fresh hypothesis: ``agreed``, ``rotation_deg`` and ``translation_m``
from the prediction, ``tracked_score`` and, where they disagreed, ``fresh_score``) and
``reestimate`` (None, or why the full estimator ran: ``reason`` = ``lost``, ``category`` or
``score``, with both shape scores).

Convention: poses as everywhere (``p_cam = ||s|| R p_nocs + t``, OpenCV camera frame, m). The
tracker assumes one camera with fixed intrinsics (:meth:`PoseTracker.reset` for another) and
objects that stay put or move smoothly; the camera may move.
"""

from priorpose.tracking.config import REMOVED_PARAMETERS, TrackerConfig
from priorpose.tracking.state import TRACK_MODES, Track, TrackedObject, pixel_box_iou
from priorpose.tracking.tracker import PoseTracker, fuse

__all__ = ["PoseTracker", "TrackerConfig", "Track", "TrackedObject", "TRACK_MODES",
           "REMOVED_PARAMETERS", "pixel_box_iou", "fuse"]
