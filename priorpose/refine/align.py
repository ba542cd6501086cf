"""The ``align`` refiner: coarse to fine, a backend's pose seeds a shape-alignment search.

A learned backend reads which way an object faces but its rotation is coarse; a shape
registration is precise but loses on shape ambiguities (a laptop flipped, a mug's hidden
handle). For each object, around the input pose ``(R0, t0, s0)``:

1. **Shape**: the backend's reconstruction of the instance (``pose.reconstruction``, NOCS)
   when it gives one, else the category prior stretched to the pose's size.
2. **Up**: when a supporting plane is found around the mask
   (:func:`~priorpose.refine.support_plane.estimate_support_plane`) and the pose's y axis is
   within ``max_tilt_deg`` of its normal, the y axis is snapped to the normal; a tilted object
   (not resting upright) keeps its own up axis.
3. **Search width** from the backend's uncertainty: the angle between its two rotation
   estimates (the regressed pose and the Umeyama fit of its NOCS, ``extras["regressed_pose"]``
   and ``extras["umeyama_pose"]``), times ``width_gain``, at least ``min_width_deg``; without
   a second estimate, ``default_width_deg``. Yaw hypotheses about the up axis: ``n_local``
   spread over ``±width``, or the full circle (``n_full``) when the width reaches
   ``full_circle_deg``. Objects symmetric about y get one (their yaw is not observable).
4. **Registration and score** of each hypothesis with the shared aligner
   (:class:`~priorpose.refine.shape_fit.ShapeAligner`: rigid ICP, finished upright about the
   table normal for an object snapped to it (``registration``); fitness, RMSE and the
   free-space/visibility term), plus ``agreement_weight`` times the backend's agreement
   ``exp(-angle(R, R0)^2 / (2 width^2))``. The input pose, scored the same way with its own
   shape, is a candidate too; the best candidate is kept, so the chosen pose never scores below
   the input. A candidate that moved more than ``width + max_extra_rotation_deg`` from the input
   is dropped.
5. **Size**: the input size times the fitted scale change, re-measured along the axes the view
   covers; symmetric categories keep the rotation about y closest to the input's.

Per object, ``extras["refine"]`` records the decision (``accepted``, ``reason``), the width,
the hypotheses, both scores (``score_*`` with the agreement term, ``fit_score_*`` the shape
score alone: comparable between poses of one observation whatever their input) and ``ms``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from priorpose.backends.base import ObservationBatch, Refiner
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame, mask_window
from priorpose.core.pose import ObjectPose
from priorpose.core.prior import CategoryPrior
from priorpose.errors import ConfigError
from priorpose.geometry import (
    closest_rotation_about_y,
    geodesic_angle_deg,
    rotation_about_axis,
    y_axis_angle_deg,
)
from priorpose.observation import depth_edge_outliers, masked_depth_pixels
from priorpose.refine.shape_fit import (
    ShapeAligner,
    ShapeFit,
    ShapeFitConfig,
    clean_points,
    instance_points,
    prior_shape_metric,
    snap_up,
)
from priorpose.refine.support_plane import (
    TABLE_HEIGHT_M,
    SupportPlane,
    estimate_support_plane,
    refit_support_plane,
)

__all__ = ["AlignRefiner", "AlignConfig", "rotation_uncertainty_deg", "mask_points"]

#: ``registration: hybrid``: two yaw starts whose coarse (Open3D) registrations end within
#: this of each other (m, degrees) reached the same basin; the finest, 4-DOF stage is run
#: once for them and its result shared (it would start from the same pose).
_SAME_BASIN_M = 0.001
_SAME_BASIN_DEG = 0.5


def mask_points(frame: RGBDFrame, mask: np.ndarray, max_points: int,
                edge_tolerance: float | None = None) -> np.ndarray:
    """``(K, 3)`` camera-frame points (m) of every valid depth pixel in ``mask`` (without its
    depth-edge outliers with ``edge_tolerance``:
    :func:`~priorpose.observation.masked_depth_pixels`), averaged on a voxel grid whose cell
    grows until at most ``max_points`` cells remain (deterministic)."""
    mask = np.asarray(mask, dtype=bool)
    window = mask_window(mask)
    if window is None:
        return np.zeros((0, 3))
    vs, us = masked_depth_pixels(frame.depth, mask, window, edge_tolerance)
    pts = frame.intrinsics.backproject(us, vs, frame.depth[vs, us]).astype(np.float64)
    if len(pts) <= max_points:
        return pts
    # per coordinate (contiguous 1-D arrays: numpy's axis-0 reductions of (N, 3) are ~10x slower)
    cols = np.ascontiguousarray(pts.T)
    lo = cols.min(1)
    extent = float((cols.max(1) - lo).max())
    cell = extent / np.sqrt(max_points)  # a depth image is a surface: ~ (extent / cell)^2
    while True:
        k = np.floor((cols - lo[:, None]) / cell).astype(np.int64)
        n = k.max(1) + 1
        keys = (k[0] * n[1] + k[1]) * n[2] + k[2]  # one integer per voxel, x-major
        if int(n.prod()) <= 8 * len(keys) + 4096:
            # a dense histogram (the grid is ~sqrt(max_points) cells a side): np.unique's
            # result without its sort; cells in increasing key order, as np.unique's
            counts = np.bincount(keys)
            occupied = counts > 0
            if int(occupied.sum()) <= max_points:
                inverse = (np.cumsum(occupied) - 1)[keys]
                counts = counts[occupied]
            else:
                inverse = None
        else:
            _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
            inverse = inverse if len(counts) <= max_points else None
        if inverse is not None:
            sums = np.stack([np.bincount(inverse, c, len(counts)) for c in cols], 1)
            return sums / counts[:, None]
        cell *= 1.15


@dataclass(frozen=True)
class AlignConfig:
    """Parameters of :class:`AlignRefiner` (angles in degrees; distances as in
    :class:`~priorpose.refine.shape_fit.ShapeFitConfig`).

    Attributes:
        use_support_plane: look for the table around the mask.
        max_tilt_deg: snap the up axis to the table normal only when the input pose's y axis
            is within this angle of it.
        width_gain: search half-width = ``width_gain`` x the backend's uncertainty.
        min_width_deg: smallest search half-width.
        default_width_deg: the half-width for poses without a second rotation estimate.
        full_circle_deg: half-widths from this up search the full circle.
        n_local: yaw hypotheses across ``±width`` (odd numbers include the input's yaw).
        n_full: yaw hypotheses of a full-circle search.
        agreement_weight: weight of the agreement with the input rotation in the score.
        max_extra_rotation_deg: a candidate may end this far beyond the search width.
        shape: ``"auto"`` (the backend's reconstruction when there is one, else the prior)
            or ``"prior"``.
        fit_scale: let the registration change the scale.
        measure: re-measure along the axes the view covers: ``"none"``, ``"size"`` (the
            extents) or ``"box"`` (extents and centre; objects without a continuous symmetry
            only: on a surface of revolution the observed interval across the axis is a chord,
            and the registration already centres it).
        measure_revolution_height: with ``measure: box``, also re-measure the height of an
            object with a continuous symmetry, and its centre along the axis (along it the
            observed interval is the height, not a chord). Off by default (first 100 val
            frames of the ``default`` preset level, and on 12 val tracking sequences the
            independent predictions lost 0.835 -> 0.872 cm); on in the
            :class:`~priorpose.tracking.PoseTracker`'s registration, where a
            tracked body of revolution otherwise keeps its first estimate's height and
            position along its axis (docs/tracking.md).
        icp_distances, icp_iterations, score_distance, rmse_weight, free_space_weight: the
            registration and score (``ShapeFitConfig``); the search starts finer than the
            geometric backend's since it starts near the answer.
        observed: the points registered: ``"mask"`` (every valid depth pixel of the mask, on
            a voxel grid sized to about ``max_points``: independent of the backend's point
            sample; chosen on val: 5°2cm 76.6 -> 81.9, and half the spread over resamplings)
            or ``"sample"`` (the backend's point sample, as the network saw it).
        registration: how a hypothesis of an object snapped upright is registered:
            ``"hybrid"`` (Open3D's rigid ICP at all but the finest distance, the up axis
            snapped again, then :meth:`~priorpose.refine.shape_fit.ShapeAligner.align_upright`
            at the finest: a turn about the table normal and a translation only), ``"upright"``
            (``align_upright`` at every distance: the most precise on val, 5°2cm 84.2 against
            83.1, and the slowest) or ``"free"`` (rigid ICP, then the snap: the earlier default;
            a prior that differs from the instance tilts the fit and the snap leaves yaw and
            position fitted to the tilt). Tilted objects always take ``"free"``.
        max_points, min_points, outlier_neighbors, outlier_std_ratio: observed-point cleaning.
        workers: objects refined in parallel threads (Open3D releases the GIL in ICP).
        min_height_m: with a support plane, observed points less than this (m) above it are
            dropped before the registration (the table a dilated mask takes in; chosen on val,
            docs/refinement.md); 0: kept.
        floor_gap_m: ``measure: box`` of an object snapped upright on a support plane: where
            its lowest observed point is at most this (m) above the plane, the bottom of its
            box is the plane (it stands on it; the points within ``min_height_m`` of the
            table are gone, so the lowest observed point is at least that high; val, v9:
            IoU75 82.3 -> 83.2, pose metrics equal, docs/refinement.md); 0: the lowest
            observed point (the earlier behaviour).
        floor_pin: with ``floor_gap_m`` and ``measure_revolution_height``, a body of
            revolution standing on the plane whose height the view does not cover (its top
            out of the image or hidden) keeps its size and has the bottom of its box put on
            the plane, instead of the registration's position along its axis (which slides
            along a cylinder's body; other shapes hold their position, and there the size an
            uncovered axis keeps is the less reliable: a tracked laptop lost 1.3 -> 2.4 cm on
            val with them pinned too). Only where the box is measured: ``measure: box``, an
            object snapped upright, a search candidate kept (an input kept as it is is not
            pinned); the shape scores are those of the registered pose, before the
            measurement. Off by default (the full estimator starts each frame from the
            network's position); on in the :class:`~priorpose.tracking.PoseTracker`'s
            refiner (``floor_pin``), where the slide accumulates from frame to frame
            (docs/tracking.md).
        edge_tolerance: the observed points leave out the mask's depth-edge outliers
            (:func:`~priorpose.observation.depth_edge_outliers` with the mask, at this
            relative tolerance: a pixel whose depth differs from the median of the mask's
            valid depths in its 5 x 5 neighbourhood by more than this times its depth): the
            flying pixels a real depth camera leaves at the object's silhouette and the
            background depth registered into the mask, which pulled the registration and
            widened the measured box. 0.02 (2 cm at 1 m), chosen on sensor-simulated val
            frames (docs/refinement.md): level on SynthNOCS depth, 5°2cm +3 to +9 points
            under the ``active-stereo`` and ``tof`` sensors. 0: every valid depth pixel of
            the mask. Missing depth (0) gives no point whatever this is.
    """

    use_support_plane: bool = True
    max_tilt_deg: float = 30.0
    width_gain: float = 2.0
    min_width_deg: float = 15.0
    default_width_deg: float = 20.0
    full_circle_deg: float = 90.0
    n_local: int = 3
    n_full: int = 12
    agreement_weight: float = 0.1
    max_extra_rotation_deg: float = 15.0
    shape: str = "prior"
    fit_scale: bool = False
    measure: str = "box"
    measure_revolution_height: bool = False
    icp_distances: tuple[float, ...] = (0.08, 0.04, 0.02)
    icp_iterations: int = 30
    score_distance: float = 0.04
    rmse_weight: float = 0.5
    free_space_weight: float = 1.0
    observed: str = "mask"
    registration: str = "hybrid"
    max_points: int = 600
    min_points: int = 30
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    workers: int = 1
    min_height_m: float = TABLE_HEIGHT_M
    floor_gap_m: float = 0.02
    floor_pin: bool = False
    edge_tolerance: float = 0.02

    def __post_init__(self) -> None:
        if self.measure not in ("none", "size", "box"):
            raise ConfigError(f"measure {self.measure!r} is not valid. Valid: "
                              "['none', 'size', 'box']")
        if self.observed not in ("sample", "mask"):
            raise ConfigError(f"observed {self.observed!r} is not valid. Valid: "
                              "['sample', 'mask']")
        if self.registration not in ("free", "upright", "hybrid"):
            raise ConfigError(f"registration {self.registration!r} is not valid. Valid: "
                              "['free', 'upright', 'hybrid']")
        for key in ("use_support_plane", "fit_scale", "measure_revolution_height", "floor_pin"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise ConfigError(f"{key} must be true or false, got {getattr(self, key)!r}")
        if self.shape not in ("auto", "prior"):
            raise ConfigError(f"shape {self.shape!r} is not valid. Valid: ['auto', 'prior']")
        for key in ("n_local", "n_full", "workers"):
            if int(getattr(self, key)) < 1:
                raise ConfigError(f"{key} must be >= 1, got {getattr(self, key)}")
        for key in ("max_tilt_deg", "width_gain", "min_width_deg", "default_width_deg",
                    "full_circle_deg", "agreement_weight", "max_extra_rotation_deg",
                    "min_height_m", "floor_gap_m"):
            if not float(getattr(self, key)) >= 0:
                raise ConfigError(f"{key} must be >= 0, got {getattr(self, key)}")
        et = self.edge_tolerance
        if isinstance(et, bool) or not isinstance(et, (int, float)) or not et >= 0:
            raise ConfigError(f"edge_tolerance must be a number >= 0 (0: off), got {et!r}")
        if int(self.min_points) < 4:
            raise ConfigError(f"min_points must be >= 4, got {self.min_points}")
        self.fit_config()  # validates the registration parameters

    def fit_config(self) -> ShapeFitConfig:
        """The registration and score parameters, as the shared aligner takes them."""
        return ShapeFitConfig.of(self)


def rotation_uncertainty_deg(pose: ObjectPose, symmetric: bool) -> float | None:
    """The angle (degrees) between the backend's two rotation estimates of ``pose``, or None.

    The neural backends return the regressed pose and the Umeyama fit of their NOCS in
    ``extras`` (``"regressed_pose"``, ``"umeyama_pose"``); where they disagree the network is
    unsure. For objects symmetric about y only the y axes are compared.
    """
    a, b = pose.extras.get("regressed_pose"), pose.extras.get("umeyama_pose")
    if not isinstance(a, dict) or not isinstance(b, dict):
        return None
    try:
        Ra = np.asarray(a["rotation"], dtype=np.float64).reshape(3, 3)
        Rb = np.asarray(b["rotation"], dtype=np.float64).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        return None
    if not (np.all(np.isfinite(Ra)) and np.all(np.isfinite(Rb))):
        return None
    return (y_axis_angle_deg if symmetric else geodesic_angle_deg)(Ra, Rb)


class AlignRefiner(Refiner):
    """Shape alignment around each input pose, kept only where it scores higher; see the
    module docstring."""

    name = "align"

    def __init__(self, config: AlignConfig | None = None, seed: int = 0):
        self.config = config or AlignConfig()
        self.seed = int(seed)

    def refine(self, batch: ObservationBatch, poses: list[ObjectPose],
               planes: Sequence[SupportPlane | None] | None = None,
               fixed: Sequence[bool] | None = None) -> list[ObjectPose]:
        """One pose per batch item: the best-scoring candidate, else the input (with a reason).

        Args:
            batch: the objects.
            poses: one input pose per object.
            planes: optional, per object, a predicted support plane (e.g. the last frame's, as
                the :class:`~priorpose.tracking.PoseTracker` carries it): it is refitted
                (:func:`~priorpose.refine.support_plane.refit_support_plane`) instead of
                searched for, and searched for where the refit fails.
            fixed: optional, per object, True where its plane is already this frame's table
                and is used as it is, without the refit (the tracker refits one table for
                the objects that share it).

        The plane used is returned in ``extras["support_plane"]`` (a
        :class:`~priorpose.refine.support_plane.SupportPlane`, camera frame; absent when
        none was found).
        """
        def one(i: int) -> ObjectPose:
            t0 = time.perf_counter()
            pose = poses[i]
            plane = None
            try:
                observed = self._observed(batch, i)
                new_pose, info, plane = self._refine_one(
                    batch.frame, batch.detections[i], observed, pose,
                    batch.priors[i] if i < len(batch.priors) else None,
                    planes[i] if planes is not None else None,
                    bool(fixed[i]) if fixed is not None else False)
            except Exception as e:  # a refiner must never turn a pose into an error
                new_pose, info = pose, {"accepted": False,
                                        "reason": f"failed: {type(e).__name__}: {e}"}
            info["ms"] = (time.perf_counter() - t0) * 1e3
            extras = {k: v for k, v in pose.extras.items() if k != "support_plane"}
            if plane is not None:
                extras["support_plane"] = plane
            return new_pose.replace(extras={**extras, "refine": info})

        workers = min(int(self.config.workers), len(poses))
        if workers <= 1:
            return [one(i) for i in range(len(poses))]
        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(one, range(len(poses))))

    def _observed(self, batch: ObservationBatch, i: int) -> np.ndarray:
        """``(K, 3)`` the observed points (camera, m) of object ``i`` that are registered:
        the mask's (``observed: mask``) or the backend's sample, both without the depth-edge
        outliers of the mask unless ``edge_tolerance`` is 0."""
        cfg, mask = self.config, batch.detections[i].mask
        tol = float(cfg.edge_tolerance) or None
        if cfg.observed == "mask":
            return mask_points(batch.frame, mask, cfg.max_points, tol)
        obs = batch.observations[i]
        if tol is None:
            return obs.points
        u, v = obs.pixels[:, 0], obs.pixels[:, 1]
        return obs.points[~depth_edge_outliers(batch.frame.depth, v, u, tol,
                                               np.asarray(mask, dtype=bool))]

    def _shape(self, pose: ObjectPose, prior: CategoryPrior | None,
               ) -> tuple[np.ndarray, str] | None:
        """``(M, 3)`` the shape in the pose's NOCS frame (``p_cam = ||s|| R p + t``) and which
        one it is (``"instance"`` or ``"prior"``); None without either."""
        if self.config.shape == "auto":
            mp = instance_points(pose, min_points=16)
            if mp is not None:
                return mp, "instance"
        if prior is None:
            return None
        return prior_shape_metric(prior.points, pose.size) / pose.scale, "prior"

    def _refine_one(self, frame: RGBDFrame, detection: Detection, observed: np.ndarray,
                    pose: ObjectPose, prior: CategoryPrior | None,
                    predicted_plane: SupportPlane | None = None, fixed_plane: bool = False,
                    ) -> tuple[ObjectPose, dict[str, Any], SupportPlane | None]:
        cfg = self.config
        plane = None

        def keep(reason: str, **more: Any
                 ) -> tuple[ObjectPose, dict[str, Any], SupportPlane | None]:
            return pose, {"accepted": False, "reason": reason, **more}, plane

        if not pose.ok:
            return keep(f"input pose is not ok ({pose.status.value})")
        if not pose.scale > 0:
            return keep("input pose has zero size")
        points = clean_points(observed, cfg.max_points, cfg.outlier_neighbors,
                              cfg.outlier_std_ratio, self.seed)
        if len(points) < cfg.min_points:
            return keep(f"too few observed points ({len(points)} < {cfg.min_points})")
        found = self._shape(pose, prior)
        if found is None:
            return keep("no model points and no prior")
        shape, shape_kind = found
        symmetric = prior is not None and prior.symmetry.kind == "continuous_y"

        refit = False
        if cfg.use_support_plane and predicted_plane is not None and fixed_plane:
            plane, refit = predicted_plane, True
        elif cfg.use_support_plane and predicted_plane is not None:
            plane = refit_support_plane(frame, detection.mask, points, predicted_plane,
                                        seed=self.seed)
            refit = plane is not None
        if cfg.use_support_plane and plane is None:
            plane = estimate_support_plane(frame, detection.mask, points, seed=self.seed)
        if plane is not None and cfg.min_height_m > 0:
            above = plane.height(points) >= cfg.min_height_m
            if int(above.sum()) >= cfg.min_points:
                points = points[above]
        R0, t0, s0 = pose.rotation, pose.translation, pose.scale
        up, snapped = R0[:, 1], False
        if plane is not None:
            tilt = float(np.degrees(np.arccos(np.clip(R0[:, 1] @ plane.normal, -1.0, 1.0))))
            if tilt <= cfg.max_tilt_deg:
                up, snapped = plane.normal, True
        base = snap_up(R0, up) if snapped else R0

        uncertainty = rotation_uncertainty_deg(pose, symmetric)
        width = (cfg.default_width_deg if uncertainty is None
                 else max(cfg.min_width_deg, cfg.width_gain * uncertainty))
        if symmetric:
            yaws = np.zeros(1)
        elif width >= cfg.full_circle_deg:
            width = 180.0
            yaws = np.arange(cfg.n_full) * 2 * np.pi / cfg.n_full
        elif cfg.n_local == 1:
            yaws = np.zeros(1)
        else:
            yaws = np.radians(np.linspace(-width, width, int(cfg.n_local)))

        aligner = ShapeAligner(points, shape, frame, plane, cfg.fit_config())
        sigma = np.radians(max(width, 1e-3))

        def scored(fit: ShapeFit) -> float:
            angle = np.radians((y_axis_angle_deg if symmetric else geodesic_angle_deg)(fit.R, R0))
            return fit.score + cfg.agreement_weight * float(np.exp(-0.5 * (angle / sigma) ** 2))

        start = aligner.evaluate(R0, t0, s0)
        candidates: list[tuple[float, ShapeFit, str]] = [(scored(start), start, "input")]
        limit = width + cfg.max_extra_rotation_deg
        coarse: list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, float]]] = []
        for yaw in yaws:
            start_R = rotation_about_axis(up, float(yaw)) @ base
            if snapped and cfg.registration == "upright":
                R, t, scale = aligner.align_upright(start_R, t0, s0, up)
            elif snapped and cfg.registration == "hybrid":
                d = aligner.config.icp_distances
                R, t, scale = aligner.align(start_R, t0, s0, distances=d[:-1], fit_scale=False)
                R = snap_up(R, up)
                same = next((done for Rc, tc, done in coarse
                             if float(np.linalg.norm(t - tc)) <= _SAME_BASIN_M
                             and geodesic_angle_deg(R, Rc) <= _SAME_BASIN_DEG), None)
                if same is not None:  # an earlier start reached this basin: the same finish
                    R, t, scale = same
                else:
                    Rc, tc = R, t
                    R, t, scale = aligner.align_upright(R, t, s0, up, distances=d[-1:])
                    coarse.append((Rc, tc, (R, t, scale)))
            else:
                R, t, scale = aligner.align(start_R, t0, s0, fit_scale=cfg.fit_scale)
            if snapped:  # stay upright on the table
                R = snap_up(R, up)
            fit = aligner.evaluate(R, t, scale)
            if not symmetric and geodesic_angle_deg(fit.R, R0) > limit:
                continue
            candidates.append((scored(fit), fit, "search"))
        best_score, best, kind = max(candidates, key=lambda c: c[0])
        info: dict[str, Any] = {
            "score_before": candidates[0][0], "score_after": best_score,
            "fit_score_before": start.score, "fit_score_after": best.score,
            "fitness_before": start.fitness, "fitness_after": best.fitness,
            "width_deg": width, "uncertainty_deg": uncertainty, "n_hypotheses": len(yaws),
            "n_fine_registrations": len(coarse) if coarse else len(yaws),
            "support_plane": plane is not None, "plane_refit": refit, "snapped_up": snapped,
            "observed_points": len(points),
            "shape": shape_kind,
        }
        if kind == "input":
            return keep("no candidate scored higher than the input", **info)
        R = best.R
        if symmetric:
            R = closest_rotation_about_y(R, R0)
        size = pose.size * (best.scale / s0)
        t = best.t
        if cfg.measure == "size":
            size = aligner.measure_size(R, t, size, symmetric)
        elif cfg.measure == "box" and (not symmetric or cfg.measure_revolution_height):
            t, size = aligner.measure_box(R, t, size, axes=(1,) if symmetric else (0, 1, 2),
                                          floor_gap_m=cfg.floor_gap_m if snapped else 0.0,
                                          floor_pin=cfg.floor_pin and symmetric)
        info.update(rotation_change_deg=geodesic_angle_deg(R, R0),
                    translation_change_m=float(np.linalg.norm(t - t0)),
                    scale_change=float(best.scale / s0 - 1.0))
        return pose.replace(rotation=R, translation=t, size=size), \
            {"accepted": True, "reason": "higher score", **info}, plane
