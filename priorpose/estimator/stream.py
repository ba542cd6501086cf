"""Running an estimator over a frame source, one JSON-ready record per frame.

:func:`predict_frames` is what ``priorpose predict --frames`` writes as JSON lines. A frame
that cannot be read, segmented or estimated gets a record with ``"ok": false`` and the error,
and the run goes on with the next frame.

Record of one frame (keys in this order)::

    frame            index in the source (0, 1, ...)
    timestamp_s      seconds; timestamp_source says from what ("name", "fps", "device")
    files            what the frame was read from (colour and depth file, or recording:stream#n)
    ok               false when the frame failed as a whole (then "error" says why)
    error            null, or {"type": exception class, "message": ...}
    intrinsics       {fx, fy, cx, cy, width, height} of the frame's camera (px)
    estimator        :meth:`PoseEstimator.describe` (the record of ``poses.json``)
    tracker          null, or the tracker's settings (:class:`TrackerConfig` fields)
    objects          one per detection, in detection order: detection (its index in the
                     frame), mask_pixels, box_xyxy (px, inclusive), detection_score, then
                     ObjectPose.to_dict(): category, status, message, score, rotation (3x3,
                     NOCS to camera), translation_m, size_m, extras (backend_ms, ...)
    timings_ms       read, segment, predict, total (wall time of this frame)

With a :class:`~priorpose.tracking.PoseTracker` (``predict --frames ... --track``) the
objects are the tracker's (:meth:`PoseTracker.update`), by track id: each has ``track_id``
(None for a detection whose pose is not ok) and ``track_mode`` (``new``, ``tracked``,
``redetected``, ``untracked``) after ``detection_score``; ``detection`` is null for an object
followed by its own mask on a frame the segmenter did not run on. ``segment`` is then the
tracker's segmentation time (0 on those frames) and ``predict`` the rest of its update. A
frame that cannot be read is skipped by the tracker (its tracks go on with the next frame).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict
from typing import Any

from priorpose.core.detection import Detection
from priorpose.estimator.estimator import PoseEstimator
from priorpose.sources.base import FrameSource, TimedFrame
from priorpose.tracking import PoseTracker, TrackedObject

__all__ = ["predict_frames"]


def _object(k: int, det: Detection, pose: Any) -> dict[str, Any]:
    return {"detection": k, "mask_pixels": int(det.mask.sum()),
            "box_xyxy": [float(v) for v in det.bbox()], "detection_score": float(det.score),
            **pose.to_dict()}


def _tracked_object(obj: TrackedObject) -> dict[str, Any]:
    return {"detection": obj.detection, "mask_pixels": int(obj.mask.sum()),
            "box_xyxy": [float(v) for v in obj.box_xyxy()],
            "detection_score": float(obj.detection_score), "track_id": obj.track_id,
            "track_mode": obj.mode, **obj.pose.to_dict()}


def predict_frames(estimator: PoseEstimator, source: FrameSource, limit: int | None = None,
                   tracker: PoseTracker | None = None) -> Iterator[dict[str, Any]]:
    """Estimate every frame of ``source``; yield one record per frame (module docstring).

    Detections come from the estimator's segmenter (and its classifier for their categories);
    an estimator without a segmenter fails every frame with a message saying so.

    Args:
        estimator: the estimator.
        source: the frames.
        limit: stop after this many frames (None: all).
        tracker: track the objects with this tracker (built on ``estimator``) instead of
            estimating every frame on its own.
    """
    from priorpose.errors import ConfigError

    if tracker is not None and tracker.estimator is not estimator:
        raise ConfigError("predict_frames: the tracker must wrap the estimator it is given")
    described = estimator.describe()
    tracking = None if tracker is None else {
        k: list(v) if isinstance(v, tuple) else v for k, v in asdict(tracker.config).items()}
    it = iter(source)
    n = 0
    while limit is None or n < limit:
        t0 = time.perf_counter()
        try:
            item: TimedFrame = next(it)
        except StopIteration:
            return
        n += 1
        t_read = time.perf_counter()
        rec: dict[str, Any] = {
            "frame": item.index, "timestamp_s": item.timestamp,
            "timestamp_source": item.timestamp_source, "files": list(item.files),
            "ok": True, "error": None, "intrinsics": asdict(source.intrinsics),
            "estimator": described, "tracker": tracking, "objects": [],
        }
        timings = {"read": 1e3 * (t_read - t0), "segment": 0.0, "predict": 0.0}
        try:
            frame = item.require()
            rec["intrinsics"] = asdict(frame.intrinsics)
            if estimator.segmenter is None:
                raise ConfigError("the estimator config has no segmenter, so frames of a "
                                  "stream have no detections: set `segmenter: tabletop`")
            if tracker is not None:
                objects = tracker.update(frame)
                timings["segment"] = tracker.timings_ms["segment"]
                timings["predict"] = tracker.timings_ms["total"] - timings["segment"]
                rec["objects"] = [_tracked_object(o) for o in objects]
            else:
                detections = estimator.segmenter.segment(frame)
                t_seg = time.perf_counter()
                timings["segment"] = 1e3 * (t_seg - t_read)
                poses = estimator.predict(frame, detections)
                timings["predict"] = 1e3 * (time.perf_counter() - t_seg)
                rec["objects"] = [_object(k, d, p)
                                  for k, (d, p) in enumerate(zip(detections, poses))]
        except Exception as e:  # one bad frame must not end the stream
            rec["ok"] = False
            rec["error"] = {"type": type(e).__name__, "message": str(e)}
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        rec["timings_ms"] = timings
        yield rec
