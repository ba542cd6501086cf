"""Tracking against independent per-frame predictions, on rendered sequences.

Both run on the same frames of sequences rendered by :func:`~priorpose.synth.render_sequence`
(a camera circling a table, ground truth per object per frame), interleaved frame by frame so
that a change in the machine's load touches both alike:

- **independent**: ``estimator.predict`` on every frame;
- **tracking**: :meth:`PoseTracker.update <priorpose.tracking.PoseTracker.update>` on every
  frame.

Masks (``masks``): ``"gt"`` gives both the ground-truth masks with their categories (an
external detector; the time is the pose estimation alone); ``"segmenter"`` gives them none:
independent predictions run the estimator's segmenter (and classifier) on every frame, the
tracker as it is configured (``detect_every``). An estimate is matched to the ground-truth
object that covers most of its mask (at least half of it; one estimate per object).

Metrics, per method, over the ground-truth objects with at least ``min_pixels`` visible pixels
in a frame ("object-frames"):

- ``coverage``: the fraction of object-frames with an ok pose;
- ``rotation_deg``, ``translation_cm``: mean errors over the object-frames where *both* methods
  have an ok pose (the same set for both); rotation about y is ignored for y-symmetric objects
  (bottle, bowl, can, a mug with its handle hidden), as in the NOCS benchmark;
- ``5deg2cm``, ``10deg5cm``: the fraction of all object-frames within both bounds (a missing
  pose counts as a failure);
- ``jitter_rotation_deg``, ``jitter_translation_cm``: the RMS over consecutive frames (both
  methods ok in both) of the change of the pose error, i.e. of the estimated pose change
  relative to the ground-truth change: for rotation the angle of ``E_f E_{f-1}^T`` with
  ``E_f = R_f G_f^T`` (for y-symmetric objects ``R_f`` turned about y to the closest of
  ``G_f``; both frames of a pair count as symmetric when one does: a mug whose handle comes
  into view), for translation ``||(t_f - g_f) - (t_{f-1} - g_{f-1})||``. A pose that follows the
  ground truth with a constant offset has zero jitter;
- ``id_switches`` (tracking): over each object's frames with a pose, how often its track id
  changed from the frame before;
- ``ms_per_frame``: wall time per frame (segmentation included where it runs), mean over all
  frames and over frames after the first (``ms_per_frame_after_first``: the tracker's first
  frame is a full estimate).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.pose_error import pose_error
from priorpose.core.symmetry import is_y_symmetric
from priorpose.errors import InvalidInputError
from priorpose.geometry import closest_rotation_about_y, geodesic_angle_deg

if TYPE_CHECKING:
    from priorpose.synth.sensors import DepthSensor

__all__ = ["MASK_SOURCES", "render_benchmark_sequences", "sequence_labels", "compare_tracking",
           "ObjectFrame", "worst_sequence"]

#: Where the masks of :func:`compare_tracking` come from.
MASK_SOURCES = ("gt", "segmenter")
_METHODS = ("independent", "tracking")


def render_benchmark_sequences(
    n_sequences: int = 3,
    n_frames: int = 30,
    seed: int = 0,
    intrinsics: CameraIntrinsics | None = None,
    n_objects: tuple[int, int] | int = (3, 5),
    n_distractors: tuple[int, int] | int = (0, 1),
    step_deg: float = 1.5,
    noise: bool = True,
    nthreads: int = 0,
    split: str = "test",
    sensor: DepthSensor | None = None,
    orbits: int = 1,
) -> list[list[Any]]:
    """``n_sequences x orbits`` rendered sequences of a SynthNOCS split: for each scene seed
    ``seed``, ``seed + 1``, ... (``n_sequences`` of them), ``orbits`` camera paths circling the
    table by ``step_deg`` per frame from starts ``360° / orbits`` apart
    (:func:`~priorpose.synth.orbit_camera_path`, ``start_deg``), the default depth noise when
    ``noise``. Ordered by scene, then orbit (:func:`sequence_labels`).

    ``sensor`` (a :class:`~priorpose.synth.sensors.DepthSensor`) makes the depth instead of
    the noise (``noise`` is then not used): every frame is that sensor's measurement, drawn
    from the frame's own seeded generator (:func:`~priorpose.synth.render_sequence`), so the
    same arguments give the same depth.

    ``split`` picks the instance shapes (:data:`priorpose.synth.scene.SPLITS`): choose the
    tracker's settings on ``"val"`` sequences, report on ``"test"`` ones."""
    from priorpose.synth import DepthNoise, orbit_camera_path, render_sequence, sample_scene

    if isinstance(orbits, bool) or not isinstance(orbits, int) or orbits < 1:
        raise InvalidInputError(f"orbits must be an integer >= 1, got {orbits!r}")
    out = []
    for s, k in sequence_labels(seed, n_sequences, orbits):
        scene = sample_scene(s, intrinsics, split=split, n_objects=n_objects,
                             n_distractors=n_distractors)
        path = orbit_camera_path(scene, n_frames, step_deg=step_deg,
                                 start_deg=360.0 * k / orbits)
        depth_noise = DepthNoise() if noise and sensor is None else None
        out.append(render_sequence(scene, path, depth_noise, nthreads=nthreads, sensor=sensor))
    return out


def sequence_labels(seed: int, n_sequences: int, orbits: int = 1) -> list[tuple[int, int]]:
    """``(scene seed, orbit)`` of each sequence :func:`render_benchmark_sequences` renders,
    in its order.

    >>> sequence_labels(200, 2, 2)
    [(200, 0), (200, 1), (201, 0), (201, 1)]
    """
    return [(s, k) for s in range(int(seed), int(seed) + int(n_sequences))
            for k in range(int(orbits))]


@dataclass(frozen=True)
class ObjectFrame:
    """One ground-truth object in one frame, with a method's pose of it (None: no ok pose).

    ``rotation_gt``/``translation_gt`` and ``rotation``/``translation``: NOCS to camera, m.
    """

    method: str
    sequence: int
    frame: int
    object_id: int
    category: str
    symmetric: bool
    rotation_gt: np.ndarray
    translation_gt: np.ndarray
    rotation: np.ndarray | None
    translation: np.ndarray | None
    track_id: int | None = None
    mode: str | None = None

    def row(self) -> dict[str, Any]:
        """The record as JSON-ready fields: which object-frame, its errors by the benchmark's
        rule (``rotation_deg``, ``translation_cm``; None without an ok pose) and, for the
        tracker, the track id and mode (``priorpose bench tracking --records``)."""
        rot, trans = _errors(self) if self.rotation is not None else (None, None)
        return {"method": self.method, "sequence": self.sequence, "frame": self.frame,
                "object_id": self.object_id, "category": self.category,
                "symmetric": bool(self.symmetric), "rotation_deg": rot,
                "translation_cm": trans, "track_id": self.track_id, "mode": self.mode}


def _match(outputs: list[tuple[np.ndarray, Any]], instance_mask: np.ndarray,
           ids: set[int]) -> dict[int, Any]:
    """``{object id: pose}``: each ok pose to the object covering most of its mask (at least
    half of it), one pose per object (the larger overlap wins)."""
    best: dict[int, tuple[int, Any]] = {}
    for mask, pose in outputs:
        if not pose.ok:
            continue
        vals = instance_mask[mask]
        if vals.size == 0:
            continue
        counts = np.bincount(vals.astype(np.int64), minlength=256)
        oid = int(np.argmax(counts))
        if oid not in ids or counts[oid] < 0.5 * vals.size:
            continue
        if oid not in best or counts[oid] > best[oid][0]:
            best[oid] = (int(counts[oid]), pose)
    return {oid: p for oid, (_, p) in best.items()}


def compare_tracking(
    estimator: Any,
    sequences: Sequence[Sequence[Any]],
    masks: str = "gt",
    tracker_config: Mapping[str, Any] | Any = None,
    min_pixels: int = 400,
    warmup: bool = True,
) -> dict[str, Any]:
    """Run both methods on ``sequences`` and summarise them (module docstring).

    Args:
        estimator: the :class:`~priorpose.estimator.PoseEstimator` of both methods.
        sequences: rendered sequences (lists of :class:`~priorpose.synth.RenderedScene`).
        masks: one of :data:`MASK_SOURCES`.
        tracker_config: the tracker's :class:`~priorpose.tracking.TrackerConfig` (or a
            mapping of its fields).
        min_pixels: ground-truth objects with fewer visible pixels in a frame are not scored
            there (and, with ``masks="gt"``, not given).
        warmup: estimate the first frame once before timing (loads the model's kernels).

    Returns:
        ``{"summary": {method: metrics}, "sequences": [{method: metrics}, ...],
        "records": [ObjectFrame, ...], "settings": {...}}``.
    """
    from priorpose.tracking import PoseTracker

    if masks not in MASK_SOURCES:
        raise InvalidInputError(f"masks {masks!r} is not valid. Valid: {list(MASK_SOURCES)}")
    if not sequences or any(len(s) == 0 for s in sequences):
        raise InvalidInputError("compare_tracking needs at least one non-empty sequence")
    if warmup:
        first = sequences[0][0]
        estimator.predict(first.frame, first.detections(min_pixels) if masks == "gt" else None)
    records: list[ObjectFrame] = []
    times: dict[str, list[tuple[int, int, float]]] = {m: [] for m in _METHODS}
    for si, seq in enumerate(sequences):
        tracker = PoseTracker(estimator, tracker_config)
        for fi, rendered in enumerate(seq):
            gt = {o.instance_id: o for o in rendered.objects
                  if not o.is_distractor and o.n_pixels >= min_pixels}
            dets = rendered.detections(min_pixels) if masks == "gt" else None
            t0 = time.perf_counter()
            if dets is None:
                found = estimator.segmenter.segment(rendered.frame)
                poses = estimator.predict(rendered.frame, found)
                outs = [(d.mask, p) for d, p in zip(found, poses)]
            else:
                poses = estimator.predict(rendered.frame, dets)
                outs = [(d.mask, p) for d, p in zip(dets, poses)]
            t1 = time.perf_counter()
            tracked = tracker.update(rendered.frame, dets)
            t2 = time.perf_counter()
            times["independent"].append((si, fi, 1e3 * (t1 - t0)))
            times["tracking"].append((si, fi, 1e3 * (t2 - t1)))
            by_method = {"independent": _match(outs, rendered.instance_mask, set(gt)),
                         "tracking": _match([(o.mask, o.pose) for o in tracked],
                                            rendered.instance_mask, set(gt))}
            for method, found_poses in by_method.items():
                for oid, o in gt.items():
                    p = found_poses.get(oid)
                    track = p.extras.get("track", {}) if p is not None else {}
                    records.append(ObjectFrame(
                        method, si, fi, oid, o.category,
                        is_y_symmetric(o.category, int(o.handle_visible)), o.rotation,
                        o.translation, None if p is None else p.rotation,
                        None if p is None else p.translation, track.get("id"),
                        track.get("mode")))
    summary = _summarise(records, times)
    per_seq = [_summarise([r for r in records if r.sequence == si],
                          {m: [x for x in v if x[0] == si] for m, v in times.items()})
               for si in range(len(sequences))]
    return {"summary": summary, "sequences": per_seq, "records": records,
            "settings": {"masks": masks, "min_pixels": min_pixels,
                         "n_sequences": len(sequences),
                         "n_frames": [len(s) for s in sequences]}}


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _errors(r: ObjectFrame) -> tuple[float, float]:
    """``(rotation °, translation cm)`` by the benchmark's one rule (:func:`core.pose_error`)."""
    assert r.rotation is not None and r.translation is not None
    e = pose_error(_rigid(r.rotation, r.translation), _rigid(r.rotation_gt, r.translation_gt),
                   r.symmetric)
    return e.rotation_deg, e.translation_cm


def _error_rotation(r: ObjectFrame) -> np.ndarray:
    """``E = R G^T`` (camera frame), ``R`` turned about y to the closest of ``G`` for
    y-symmetric objects."""
    assert r.rotation is not None
    R = closest_rotation_about_y(r.rotation, r.rotation_gt) if r.symmetric else r.rotation
    return R @ r.rotation_gt.T


def _summarise(records: list[ObjectFrame], times: dict[str, list[tuple[int, int, float]]]
               ) -> dict[str, dict[str, float]]:
    key = {m: {(r.sequence, r.frame, r.object_id): r for r in records if r.method == m}
           for m in _METHODS}
    both = [k for k in key["independent"] if key["independent"][k].rotation is not None
            and k in key["tracking"] and key["tracking"][k].rotation is not None]
    both_set = set(both)
    out: dict[str, dict[str, float]] = {}
    for m in _METHODS:
        recs = list(key[m].values())
        n = len(recs)
        ok = [r for r in recs if r.rotation is not None]
        errs = [_errors(key[m][k]) for k in both]
        all_errs = [_errors(r) for r in ok]
        jit_r, jit_t = [], []
        for (s, f, o) in both:
            prev = (s, f - 1, o)
            if prev not in both_set:
                continue
            a, b = key[m][prev], key[m][(s, f, o)]
            if a.symmetric != b.symmetric:  # a mug's handle came into or out of view
                a = dataclasses.replace(a, symmetric=True)
                b = dataclasses.replace(b, symmetric=True)
            E0, E1 = _error_rotation(a), _error_rotation(b)
            jit_r.append(geodesic_angle_deg(E1, E0))
            assert a.translation is not None and b.translation is not None
            d = (b.translation - b.translation_gt) - (a.translation - a.translation_gt)
            jit_t.append(100.0 * float(np.linalg.norm(d)))
        ms = [t for _, _, t in times[m]]
        ms_later = [t for _, f, t in times[m] if f > 0]
        ids = {(r.sequence, r.track_id) for r in ok if r.track_id is not None}
        out[m] = {
            "object_frames": float(n),
            "coverage": len(ok) / n if n else float("nan"),
            "compared": float(len(both)),
            "rotation_deg": float(np.mean([e[0] for e in errs])) if errs else float("nan"),
            "translation_cm": float(np.mean([e[1] for e in errs])) if errs else float("nan"),
            "5deg2cm": sum(r <= 5 and t <= 2 for r, t in all_errs) / n if n else float("nan"),
            "10deg5cm": sum(r <= 10 and t <= 5 for r, t in all_errs) / n if n else float("nan"),
            "jitter_rotation_deg": float(np.sqrt(np.mean(np.square(jit_r)))) if jit_r
            else float("nan"),
            "jitter_translation_cm": float(np.sqrt(np.mean(np.square(jit_t)))) if jit_t
            else float("nan"),
            "ms_per_frame": float(np.mean(ms)) if ms else float("nan"),
            "ms_per_frame_after_first": float(np.mean(ms_later)) if ms_later else float("nan"),
        }
        if m == "tracking":
            out[m]["track_ids"] = float(len(ids))
            out[m]["id_switches"] = float(_id_switches(ok))
            for mode in ("new", "tracked", "fresh", "redetected"):
                out[m][mode] = float(sum(r.mode == mode for r in ok))
    return out


def _id_switches(records: list[ObjectFrame]) -> int:
    """Over each ground-truth object's frames with an ok tracked pose, in order: how many
    times its track id differs from the one before (a frame without a pose in between does
    not count; a new id after one does)."""
    last: dict[tuple[int, int], int | None] = {}
    n = 0
    for r in sorted(records, key=lambda r: (r.sequence, r.object_id, r.frame)):
        key = (r.sequence, r.object_id)
        if key in last and r.track_id != last[key]:
            n += 1
        last[key] = r.track_id
    return n


def worst_sequence(per_sequence: Sequence[Mapping[str, Mapping[str, float]]]) -> int | None:
    """The index of the sequence where tracking falls furthest behind independent
    predictions: the largest drop of 5°2cm, then of the mean rotation error (None for
    none)."""
    if not per_sequence:
        return None

    def key(i: int) -> tuple[float, float]:
        ind, trk = per_sequence[i]["independent"], per_sequence[i]["tracking"]
        d5 = float(ind["5deg2cm"]) - float(trk["5deg2cm"])
        dr = float(trk["rotation_deg"]) - float(ind["rotation_deg"])
        return (d5 if np.isfinite(d5) else -1e9, dr if np.isfinite(dr) else -1e9)

    return max(range(len(per_sequence)), key=key)
