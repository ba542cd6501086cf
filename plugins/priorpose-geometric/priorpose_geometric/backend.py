"""The geometric backend: fit the category prior to the observed points, no training.

For each object:

1. Clean the observed points (drop NaNs and repeats, Open3D statistical outlier removal).
2. Find "up": the supporting plane around the mask
   (:func:`priorpose.refine.support_plane.estimate_support_plane`); its normal is the canonical
   y axis. Without a plane, each of the six signed principal axes of the points is tried as up.
3. Hypotheses: rotations with that up axis and ``n_yaw`` yaw angles about it (one for objects
   symmetric about y), an initial scale from the observed extents (the height above the plane
   when there is one) and a centre pushed behind the visible surface (on the plane).
4. Open3D ICP, coarse to fine: rigid point-to-point of the observed points onto the scaled
   prior (one-sided, as the view shows only one side of the object), then point-to-point with
   scaling of the prior's camera-facing part (Open3D hidden-point removal) onto the
   observation, where both clouds show the same surface and the scale is well posed.
5. Score each hypothesis with the fitness and RMSE of the observed points and a visibility
   term: posed model points that would be seen in front of the measured depth (or below the
   table) contradict the observation. The best hypothesis wins.
6. With a table, the rotation is tilted (minimally) so that its y axis is the table normal.
   Size: the prior's extents times the fitted scale, replaced by the observed extent along
   axes the view covers completely; x and z extents are equal for y-symmetric categories,
   whose rotation is canonicalized about y (the canonical z axis faces the camera).

The registration and the score are priorpose's shared shape aligner
(:mod:`priorpose.refine.shape_fit`), which the ``align`` refiner uses too.

Convention: ``p_cam = ||s|| R p_nocs + t`` (OpenCV camera frame, metres; NOCS y up).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from priorpose.backends.base import Backend, ObservationBatch
from priorpose.core import CategoryPrior, Detection, ObjectPose, PoseStatus, RGBDFrame
from priorpose.errors import ConfigError
from priorpose.geometry import closest_rotation_about_y, rotation_about_axis
from priorpose.observation import ObjectObservation
from priorpose.refine.shape_fit import (
    ShapeAligner,
    ShapeFit,
    ShapeFitConfig,
    centred_on_box,
    clean_points,
    frame_with_up,
    snap_up,
)
from priorpose.refine.support_plane import estimate_support_plane

__all__ = ["GeometricBackend", "GeometricConfig"]


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of :class:`GeometricBackend`.

    Attributes:
        n_yaw: yaw hypotheses about the up axis for categories without symmetry.
        use_support_plane: look for the table around the mask to fix the up axis.
        icp_distances: coarse-to-fine ICP correspondence distances, NOCS units (prior box
            diagonal is about 1).
        icp_iterations: ICP iterations per distance.
        max_points: observed points kept (random subset) for the registration.
        min_points: fewer cleaned points than this gives ``TOO_FEW_POINTS``.
        outlier_neighbors, outlier_std_ratio: Open3D statistical outlier removal.
        score_distance: inlier distance of the score, as a fraction of the observed points'
            bounding-box diagonal (the same for every hypothesis of an object).
        free_space_weight: weight of the visibility penalty in the score.
    """

    n_yaw: int = 12
    use_support_plane: bool = True
    icp_distances: tuple[float, ...] = (0.15, 0.08, 0.04, 0.02)
    icp_iterations: int = 30
    max_points: int = 600
    min_points: int = 30
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    score_distance: float = 0.04
    free_space_weight: float = 1.0

    def __post_init__(self) -> None:
        if int(self.n_yaw) < 1:
            raise ConfigError(f"n_yaw must be >= 1, got {self.n_yaw}")
        if int(self.min_points) < 4:
            raise ConfigError(f"min_points must be >= 4, got {self.min_points}")
        self.fit_config()  # validates the registration parameters

    def fit_config(self) -> ShapeFitConfig:
        """The registration and score parameters, as the shared aligner takes them."""
        return ShapeFitConfig.of(self)


class GeometricBackend(Backend):
    """Training-free pose estimation by registering the category prior; see the module doc.

    Args:
        priors: category -> prior (the ``BuildContext.priors``; the batch's priors are used
            when a batch brings them).
        config: the parameters.
        seed: seeds the point subsampling and the support plane's RANSAC (per object: an
            object's result never depends on the others, or on other threads).
    """

    name = "geometric"

    def __init__(self, priors: Mapping[str, CategoryPrior] | None = None,
                 config: GeometricConfig | None = None, seed: int = 0):
        self.priors = dict(priors or {})
        self.config = config or GeometricConfig()
        self.seed = int(seed)

    def estimate(self, batch: ObservationBatch) -> list[ObjectPose]:
        """One pose per object of the batch (objects are independent: a plain loop)."""
        poses = []
        for i in range(len(batch)):
            category = batch.categories[i]
            prior = batch.priors[i] if i < len(batch.priors) else self.priors.get(category)
            if prior is None:
                poses.append(ObjectPose.failure(category, PoseStatus.UNKNOWN_CATEGORY,
                                                f"no prior for category {category!r}"))
                continue
            start = time.perf_counter()
            try:
                pose = self._estimate_one(batch.frame, batch.detections[i],
                                          batch.observations[i], prior)
            except Exception as e:  # one object's failure must not lose the others
                pose = ObjectPose.failure(category, PoseStatus.BACKEND_FAILED,
                                          f"geometric backend failed: {type(e).__name__}: {e}")
            if pose.ok:
                ms = (time.perf_counter() - start) * 1e3
                pose = pose.replace(extras={**pose.extras, "timings_ms": {"total": ms}})
            poses.append(pose)
        return poses

    # -- one object ------------------------------------------------------------------------

    def _estimate_one(self, frame: RGBDFrame, detection: Detection, obs: ObjectObservation,
                      prior: CategoryPrior) -> ObjectPose:
        cfg = self.config
        category = prior.category
        points = clean_points(obs.points, cfg.max_points, cfg.outlier_neighbors,
                              cfg.outlier_std_ratio, self.seed)
        if len(points) < cfg.min_points:
            return ObjectPose.failure(
                category, PoseStatus.TOO_FEW_POINTS,
                f"{len(points)} usable points after cleaning (< {cfg.min_points})")

        plane = None
        if cfg.use_support_plane:
            plane = estimate_support_plane(frame, detection.mask, points, seed=self.seed)
        symmetric = prior.symmetry.kind == "continuous_y"
        model, extents = centred_on_box(prior.points)
        aligner = ShapeAligner(points, model, frame, plane, cfg.fit_config())
        centroid = points.mean(0)
        towards_camera = -centroid / np.linalg.norm(centroid)

        ups = [plane.normal] if plane is not None else self._principal_axes(points)
        yaws = [0.0] if symmetric else np.arange(cfg.n_yaw) * 2 * np.pi / cfg.n_yaw
        best: ShapeFit | None = None
        for up in ups:
            base = frame_with_up(up, towards_camera)
            for yaw in yaws:
                R0 = base @ rotation_about_axis("y", yaw)
                s0, t0 = aligner.initial_scale_and_centre(R0)
                fit = aligner.register(R0, t0, s0)
                if best is None or fit.score > best.score:
                    best = fit
        assert best is not None

        R = best.R
        if symmetric:  # canonical representative: the z axis faces the camera
            R = closest_rotation_about_y(R, frame_with_up(R[:, 1], -best.t))
        size = aligner.measure_size(R, best.t, best.scale * extents, symmetric)
        # Polish: rigid ICP onto the prior stretched to that size, then measure the size again.
        R, t = aligner.polish(model * (size / extents), R, best.t, best.scale)
        if plane is not None:  # upright on the table: the canonical y axis is its normal
            R = snap_up(R, plane.normal)
        size = aligner.measure_size(R, t, size, symmetric)
        extras: dict[str, Any] = {
            "fitness": best.fitness,
            "rmse_m": best.rmse,
            "free_space_violation": best.violation,
            "support_plane": plane is not None,
            "n_hypotheses": len(ups) * len(yaws),
        }
        confidence = float(np.clip(best.fitness - best.violation, 0.0, 1.0))
        return ObjectPose(category, R, t, size, score=detection.score * confidence,
                          extras=extras)

    @staticmethod
    def _principal_axes(points: np.ndarray) -> list[np.ndarray]:
        """The six signed principal axes of the points (up candidates without a plane)."""
        _, _, Vt = np.linalg.svd(points - points.mean(0), full_matrices=False)
        return [sign * axis for axis in Vt for sign in (1.0, -1.0)]
