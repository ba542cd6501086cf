"""The filtering tracker: each frame, the prediction and a fresh estimate compete.

See the package docstring (:mod:`priorpose.tracking`) for the steps of one
:meth:`PoseTracker.update`.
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
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.symmetry import is_y_symmetric
from priorpose.errors import InvalidInputError, TrackingError
from priorpose.estimator.estimator import (
    PoseEstimator,
    _checked_detections,
    _plausible,
    _pose_problem,
)
from priorpose.geometry import closest_rotation_about_y, geodesic_angle_deg, y_axis_angle_deg
from priorpose.observation import ObjectObservation
from priorpose.refine.align import AlignConfig, AlignRefiner
from priorpose.refine.support_plane import SupportPlane
from priorpose.tracking.association import associate
from priorpose.tracking.config import TrackerConfig
from priorpose.tracking.masks import carried_plane, own_masks, refit_shared_tables
from priorpose.tracking.motion import fit_motion
from priorpose.tracking.state import (
    Track,
    TrackedObject,
    box_and_centre,
    fit_score,
    plane_in_object,
    table_normal,
)

__all__ = ["PoseTracker"]

#: The tracked registration's yaw window (degrees): the width of the refiner's agreement
#: term around the start (one registration, no yaw search: the fresh hypothesis covers turns).
_TRACK_WIDTH_DEG = 10.0
#: Frames in a row the camera motion may be carried on without a fit before it is taken as
#: still.
_MAX_COAST = 3
#: The fresh hypothesis agrees in translation within this fraction of ``||s||`` ...
_AGREE_FRACTION = 0.25
#: ... but at least this (m).
_AGREE_MIN_M = 0.02


def _rigid4(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = A, b
    return T


def _start_pose(R: np.ndarray, t: np.ndarray, score: float, track: Track) -> ObjectPose:
    """A registration start: ``R``, ``t`` with the track's category, size and shape, without
    the backend's extras (the refiner would widen its search from their disagreement)."""
    return ObjectPose(track.category, R, t, track.size, score,
                      reconstruction=track.reconstruction)


def fuse(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray, w: float,
         symmetric: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)``: ``(R_a, t_a)`` moved the fraction ``w`` of the way to ``(R_b, t_b)``
    (rotation by slerp, translation linearly); for a body symmetric about y, ``R_b`` is first
    turned about its y axis to the closest of ``R_a`` (only its axis counts).

    >>> R, t = fuse(np.eye(3), np.zeros(3), np.eye(3), np.ones(3), 0.25)
    >>> t.tolist()
    [0.25, 0.25, 0.25]
    """
    if symmetric:
        R_b = closest_rotation_about_y(R_b, R_a)
    R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([R_a, R_b])))([w]).as_matrix()[0]
    return R, (1.0 - w) * np.asarray(t_a) + w * np.asarray(t_b)


@dataclass
class _Job:
    """A track to estimate in this frame: its mask and where it came from."""

    track: Track
    mask: np.ndarray
    detection: int | None
    score: float
    plane: SupportPlane | None = None  # the plane its own mask was cut with
    centre: np.ndarray | None = None  # the median of the mask's depth points (camera, m)
    fresh_size: np.ndarray | None = None  # the size of this frame's agreeing fresh hypothesis
    _observation: Any = dataclasses.field(default=None, repr=False)
    _observed: bool = False

    def observation(self, estimator: PoseEstimator, frame: RGBDFrame
                    ) -> ObjectObservation | None:
        """The estimator's observation of the mask (None: too few depth points), made once."""
        if not self._observed:
            self._observation = estimator.observe(frame, Detection(self.mask))
            self._observed = True
        return self._observation


class PoseTracker:
    """Follows the objects of a frame sequence by filtering (:mod:`priorpose.tracking`).

    Args:
        estimator: the estimator of new objects, fresh hypotheses (its backend) and
            re-detections (backend and refiner); its segmenter gives the detections when
            :meth:`update` gets none, its classifier labels them, and its ``align``
            refiner's parameters are the tracked registration's.
        config: a :class:`TrackerConfig`, a mapping of its fields, or None (defaults).
        **overrides: fields of :class:`TrackerConfig` that replace the config's.

    Raises:
        InvalidInputError: ``estimator`` is not a :class:`PoseEstimator`.
        ConfigError: an unknown, removed or invalid tracker parameter.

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
        #: the tracked registration: the estimator's ``align`` parameters, one start (no yaw
        #: search), its coarsest and finest distances, the height of a body of revolution
        #: measured and its foot pinned to the table
        self.refiner = AlignRefiner(dataclasses.replace(
            own, default_width_deg=_TRACK_WIDTH_DEG,
            min_width_deg=min(own.min_width_deg, _TRACK_WIDTH_DEG),
            full_circle_deg=max(own.full_circle_deg, _TRACK_WIDTH_DEG + 1.0), n_local=1,
            icp_distances=(own.icp_distances[0], own.icp_distances[-1]),
            measure_revolution_height=True, floor_pin=True), seed=estimator.config.seed)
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
        #: own masks, fresh hypotheses and the registration of tracked objects),
        #: ``estimate`` (the full estimator on new and re-detected objects), ``total``
        self.timings_ms: dict[str, float] = {}
        self._motion: tuple[np.ndarray, np.ndarray] | None = None  # last frame-to-frame
        self._coasting = 0
        self._camera = np.eye(4)  # T_cam_from_world, world = the first frame's camera
        #: ``motion: scene``: the last :meth:`update`'s camera: ``camera`` (``(4, 4)``
        #: ``T_cam_from_world``, the world being the camera of the tracker's first frame,
        #: composed from the frame-to-frame motions), ``motion`` (``(4, 4)``
        #: ``T_now_from_before``), ``estimated`` (fitted on ``objects`` tracks this frame, not
        #: carried on), ``outliers`` (ids of the tracks that did not fit: moved objects),
        #: ``coasting`` (frames in a row carried on); empty for ``motion: static``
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
        predicted = {tr.id: self._predict(tr) for tr in live}
        found_before = [tr for tr in live if tr.last_frame == self.frame_index - 1]

        segmented = dets is None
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
            matched, new, centres = associate(frame, live, predicted, dets)
            for tr in live:
                if tr.id in matched:
                    k = matched[tr.id]
                    jobs.append(_Job(tr, dets[k].mask, k, dets[k].score, centre=centres[k]))
        else:
            followed = [tr for tr in live if tr.missed == 0]
            own = own_masks(frame, followed, predicted, found_before,
                            self.estimator.config.min_points, self.refiner.config.min_height_m,
                            self.estimator.config.seed)
            for tr in followed:
                if tr.id in own:
                    mask, plane, centre = own[tr.id]
                    jobs.append(_Job(tr, mask, None, 1.0, plane, centre))
        relabeled = self._relabel(frame, jobs) if segmented and dets is not None else set()
        for job in jobs:  # the prediction moves as the observed points moved
            tr = job.track
            if job.centre is not None:
                hyp = predicted[tr.id]
                shift = job.centre - (tr.points_centre + hyp.translation - tr.pose.translation)
                predicted[tr.id] = hyp.replace(translation=hyp.translation + shift)

        results: list[TrackedObject] = []
        tracked = [j for j in jobs if j.track.missed == 0 and j.track.id not in relabeled]
        redetect: list[tuple[_Job, ObjectPose | None, str]] = [
            (j, None, "category" if j.track.id in relabeled else "lost")
            for j in jobs if j.track.missed > 0 or j.track.id in relabeled]
        if tracked:
            for job, pose, mode, info in self._filter(frame, tracked, predicted,
                                                      found_before):
                score = fit_score(pose) if pose.ok else None
                if score is None or score < cfg.redetect_below:
                    redetect.append((job, pose if pose.ok else None, "score"))
                else:
                    results.append(self._accept(job, pose, mode, frame, info))
        timings["track"] = 1e3 * (time.perf_counter() - t)

        t = time.perf_counter()
        if redetect:
            poses = self.estimator.predict(frame, [Detection(j.mask, j.track.category, j.score)
                                                   for j, _, _ in redetect])
            for (job, tracked_pose, reason), pose in zip(redetect, poses):
                a = fit_score(pose) if pose.ok else None
                b = None if tracked_pose is None else fit_score(tracked_pose)
                mode = "redetected"
                if tracked_pose is not None and b is not None and (a is None or b >= a):
                    pose, mode = tracked_pose, "tracked"
                if pose.ok:
                    results.append(self._accept(job, pose, mode, frame, None,
                                                {"reason": reason, "fresh_score": a,
                                                 "tracked_score": b}))
        if new:
            assert dets is not None
            labeled = self.estimator.classify(frame, [dets[k] for k in new]) if any(
                dets[k].category is None for k in new) else [(dets[k], None) for k in new]
            poses = self.estimator.predict(frame, [d for d, _ in labeled])
            for k, pose, (det, label_score) in zip(new, poses, labeled):
                if pose.ok:
                    tr = self._start(pose, dets[k].mask, frame)
                    tr.segmented = segmented
                    if label_score is not None and det.category is not None:
                        tr.category_scores = {det.category: float(label_score)}
                    results.append(self._output(tr, pose, dets[k].mask, k, dets[k].score,
                                                "new"))
                else:
                    results.append(TrackedObject(None, pose, dets[k].mask, k, "untracked",
                                                 dets[k].score))
        timings["estimate"] = 1e3 * (time.perf_counter() - t)
        for tr in live:  # not found: it goes on as predicted
            if tr.last_frame != self.frame_index:
                tr.missed += 1
                tr.previous = None
                hyp = predicted[tr.id]
                tr.points_centre = tr.points_centre + (hyp.translation - tr.pose.translation)
                tr.pose = hyp
        self.tracks = [tr for tr in self.tracks if tr.missed < cfg.max_missed]
        self._update_motion()
        results.sort(key=lambda r: (r.track_id is None, r.track_id or 0, r.detection or 0))
        timings["total"] = 1e3 * (time.perf_counter() - t_start)
        self.timings_ms = timings
        return results

    # -- steps ------------------------------------------------------------------------------

    def _predict(self, tr: Track) -> ObjectPose:
        """The track's pose in the new frame: its pose moved by the camera's last motion
        (``motion: scene``, where known), with its filtered size and shape."""
        R, t = tr.pose.rotation, tr.pose.translation
        if self.config.motion == "scene" and self._motion is not None:
            A, b = self._motion
            R, t = A @ R, A @ t + b
        return ObjectPose(tr.category, R, t, tr.size, tr.pose.score,
                          reconstruction=tr.reconstruction)

    def _filter(self, frame: RGBDFrame, jobs: list[_Job], predicted: dict[int, ObjectPose],
                found_before: list[Track]
                ) -> list[tuple[_Job, ObjectPose, str, dict[str, Any] | None]]:
        """Per tracked job: ``(job, pose, mode, fresh info)``: the prediction and, on its
        fresh frames, the network's estimate, fused or competing, registered on the mask."""
        cfg, est = self.config, self.estimator
        out: list[tuple[_Job, ObjectPose, str, dict[str, Any] | None]] = []
        items: list[int] = []
        dets, obs = [], []
        for j, job in enumerate(jobs):
            o = job.observation(est, frame)
            if o is not None:
                items.append(j)
                dets.append(Detection(job.mask, job.track.category, job.score))
                obs.append(o)
        results: dict[int, tuple[ObjectPose, str, dict[str, Any] | None]] = {
            j: (ObjectPose.failure(jobs[j].track.category, PoseStatus.TOO_FEW_POINTS,
                                   "too few depth points in the track's mask"), "tracked", None)
            for j in range(len(jobs)) if j not in items}
        if items:
            cats = [jobs[j].track.category for j in items]
            batch = ObservationBatch(frame, dets, obs, cats, [est.priors[c] for c in cats])
            fresh_n = [n for n, j in enumerate(items)
                       if self.frame_index - jobs[j].track.fresh_frame >= cfg.fresh_every]
            fresh: dict[int, ObjectPose] = {}
            if fresh_n:
                try:
                    net = est._run_backend(batch.subset(fresh_n))
                    fresh = {n: p for n, p in zip(fresh_n, net) if p.ok}
                except Exception:  # no fresh hypothesis this frame; the predictions go on
                    fresh = {}
            # the registration starts: (item n, start pose, which) -- two where they disagree
            starts: list[tuple[int, ObjectPose, str]] = []
            infos: dict[int, dict[str, Any]] = {}
            for n, j in enumerate(items):
                tr = jobs[j].track
                P = predicted[tr.id]
                F = fresh.get(n)
                if F is None:
                    starts.append((n, P, "tracked"))
                    continue
                sym = is_y_symmetric(tr.category)
                rot = (y_axis_angle_deg if sym else geodesic_angle_deg)(P.rotation, F.rotation)
                dist = float(np.linalg.norm(P.translation - F.translation))
                agree = rot <= cfg.agree_deg and dist <= max(_AGREE_MIN_M,
                                                              _AGREE_FRACTION * P.scale)
                infos[n] = {"agreed": bool(agree), "rotation_deg": rot, "translation_m": dist,
                            "pose": F}
                if agree:
                    R, t = fuse(P.rotation, P.translation, F.rotation, F.translation,
                                cfg.fresh_weight, sym)
                    starts.append((n, _start_pose(R, t, P.score, tr), "tracked"))
                else:
                    starts.append((n, P, "tracked"))
                    starts.append((n, _start_pose(F.rotation, F.translation, F.score, tr), "fresh"))
            sub = [n for n, _, _ in starts]
            rbatch = ObservationBatch(frame, [batch.detections[n] for n in sub],
                                      [batch.observations[n] for n in sub],
                                      [batch.categories[n] for n in sub],
                                      [batch.priors[n] for n in sub])
            # the table under each: its own mask's (refitted when the mask was cut), else
            # the carried one, refitted once per table the objects share
            carried = [None if jobs[j].plane is not None
                       else carried_plane(jobs[j].track, predicted, found_before) for j in items]
            tables = refit_shared_tables(frame, [jobs[j].mask for j in items],
                                         [batch.observations[n].points
                                          for n in range(len(items))],
                                         carried, est.config.seed)
            for n, j in enumerate(items):
                if jobs[j].plane is not None:
                    tables[n] = jobs[j].plane
            planes = [tables[n] or carried[n] for n in sub]
            fixed = [tables[n] is not None for n in sub]
            inputs = [p for _, p, _ in starts]
            try:
                refined = self.refiner.refine(rbatch, [p.copy() for p in inputs], planes,
                                              fixed)
            except Exception as e:  # the align refiner keeps its input itself; belt and braces
                refined = [p.replace(extras={**p.extras, "refine_error":
                                             f"{type(e).__name__}: {e}"}) for p in inputs]
            best: dict[int, tuple[ObjectPose, str, float | None]] = {}
            scores: dict[int, dict[str, float | None]] = {}
            for (n, start, which), pose in zip(starts, refined):
                if not isinstance(pose, ObjectPose) or _pose_problem(pose) is not None:
                    pose = start.replace(extras={**start.extras,
                                                 "refine_error": "invalid refined pose"})
                pose = _plausible(pose, batch.priors[n])
                s = fit_score(pose) if pose.ok else None
                scores.setdefault(n, {})[f"{which}_score"] = s
                if n not in best or (s is not None and (best[n][2] is None or s > best[n][2])):
                    best[n] = (pose, which, s)
            for n, j in enumerate(items):
                pose, which, _ = best[n]
                info = infos.get(n)
                if info is not None:
                    info = {**{k: v for k, v in info.items() if k != "pose"}, **scores[n]}
                    jobs[j].track.fresh_frame = self.frame_index
                    fp = infos[n]["pose"]
                    if infos[n]["agreed"] or which == "fresh":
                        rec = fp.reconstruction
                        if rec is not None:
                            rel = pose.rotation.T @ fp.rotation
                            rec = dataclasses.replace(
                                rec, points_nocs=np.asarray(rec.points_nocs) @ rel.T)
                        jobs[j].track.add_shape(rec, restart=which == "fresh")
                        jobs[j].fresh_size = np.asarray(fp.size, dtype=np.float64)
                results[j] = (pose, which, info)
        for j, job in enumerate(jobs):
            pose, which, info = results[j]
            out.append((job, pose, which, info))
        return out

    def _relabel(self, frame: RGBDFrame, jobs: list[_Job]) -> set[int]:
        """On a frame of the tracker's own segmenter: the classifier labels the masks of the
        tracks it labelled again; each label's score is added to the track's sum for that
        category, and a track whose highest sum is now another category takes it (and is
        estimated again as it). Returns the ids of those."""
        todo = [j for j in jobs if j.track.category_scores is not None]
        out: set[int] = set()
        if not todo or self.estimator.classifier is None:
            return out
        labels = self.estimator.classify(frame, [Detection(j.mask) for j in todo],
                                         [j.observation(self.estimator, frame) for j in todo])
        for job, (det, score) in zip(todo, labels):
            tr = job.track
            if score is None or det.category is None or det.category not in \
                    self.estimator.priors:
                continue
            sums = tr.category_scores
            assert sums is not None
            sums[det.category] = sums.get(det.category, 0.0) + float(score)
            top = max(sums, key=lambda c: sums[c])
            if top != tr.category:
                tr.category = top
                tr.shape_sum, tr.shape_count = None, 0
                out.add(tr.id)
        return out

    def _update_motion(self) -> None:
        """``motion: scene``, after a frame: the camera's motion from the tracks found in this
        frame and the one before (:func:`~priorpose.tracking.motion.fit_motion`), or the last
        one carried on for up to ``_MAX_COAST`` frames, else none (still)."""
        if self.config.motion != "scene":
            return
        pairs = [tr for tr in self.tracks if tr.last_frame == self.frame_index
                 and tr.previous is not None]
        fit = None
        if len(pairs) >= 2:
            before = np.array([tr.previous.translation for tr in pairs])  # type: ignore[union-attr]
            after = np.array([tr.pose.translation for tr in pairs])
            nb = [None if tr.plane is None else tr.previous.rotation @ tr.plane.normal  # type: ignore[union-attr]
                  for tr in pairs]
            na = [table_normal(tr) for tr in pairs]
            fit = fit_motion(before, after, nb, na)
        info: dict[str, Any] = {"estimated": fit is not None, "objects": 0, "outliers": [],
                                "coasting": 0}
        if fit is not None:
            A, b, inliers = fit
            self._motion, self._coasting = (A, b), 0
            info["objects"] = len(inliers)
            info["outliers"] = sorted(tr.id for i, tr in enumerate(pairs) if i not in inliers)
        elif self._motion is not None and self._coasting < _MAX_COAST:
            self._coasting += 1
        else:
            self._motion, self._coasting = None, 0
        info["coasting"] = self._coasting
        M = np.eye(4) if self._motion is None else _rigid4(*self._motion)
        if self.frame_index > 0:
            self._camera = M @ self._camera
        info.update(motion=M, camera=self._camera.copy())
        self.scene = info

    def _accept(self, job: _Job, pose: ObjectPose, mode: str, frame: RGBDFrame,
                fresh: dict[str, Any] | None, reestimate: dict[str, Any] | None = None
                ) -> TrackedObject:
        """Update the job's track with its pose of this frame and return it as a result."""
        tr = job.track
        if mode == "redetected":  # a full estimate: the size and the shape start again
            tr.fresh_frame = self.frame_index
            tr.add_size(pose.size, restart=True)
            tr.add_shape(pose.reconstruction, restart=True)
        else:
            # observations only: a size the registration kept (a body of revolution whose
            # height the view does not cover keeps the start's, which is the track's own
            # mean) would lock the mean in; the fresh hypothesis's size is one
            if not np.allclose(pose.size, tr.size, rtol=0.0, atol=1e-6):
                tr.add_size(pose.size)
            if job.fresh_size is not None:
                tr.add_size(job.fresh_size)
        pose = pose.replace(size=tr.size, reconstruction=tr.reconstruction or
                            pose.reconstruction)
        consecutive = tr.last_frame == self.frame_index - 1
        tr.previous = tr.pose if consecutive else None
        tr.pose = pose
        tr.score = fit_score(pose)
        tr.plane = plane_in_object(pose.extras.get("support_plane"), pose) or tr.plane
        centre = job.centre if job.centre is not None else box_and_centre(frame, job.mask)[1]
        if centre is not None:
            tr.points_centre = centre
        tr.last_frame = self.frame_index
        tr.missed = 0
        return self._output(tr, pose, job.mask, job.detection, job.score, mode, fresh,
                            reestimate)

    def _start(self, pose: ObjectPose, mask: np.ndarray, frame: RGBDFrame) -> Track:
        centre = box_and_centre(frame, mask)[1]
        tr = Track(self._next_id, pose.category, pose,
                   pose.translation.copy() if centre is None else centre,
                   plane_in_object(pose.extras.get("support_plane"), pose),
                   np.asarray(pose.size, dtype=np.float64).copy(), 1,
                   self.frame_index, self.frame_index, self.frame_index,
                   score=fit_score(pose))
        tr.add_shape(pose.reconstruction)
        self._next_id += 1
        self.tracks.append(tr)
        return tr

    def _output(self, tr: Track, pose: ObjectPose, mask: np.ndarray, k: int | None,
                score: float, mode: str, fresh: dict[str, Any] | None = None,
                reestimate: dict[str, Any] | None = None) -> TrackedObject:
        info = {"id": tr.id, "mode": mode, "age": self.frame_index - tr.start_frame,
                "fit_score": fit_score(pose), "fresh": fresh, "reestimate": reestimate}
        pose = pose.replace(extras={**pose.extras, "track": info})
        return TrackedObject(tr.id, pose, mask, k, mode, float(score))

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
            dets = _checked_detections(frame, detections)
        self._intrinsics = frame.intrinsics
        return dets
