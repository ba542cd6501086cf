"""The geometric backend: fit the category prior to the observed points, no training.

For each object:

1. Clean the observed points (drop NaNs and repeats, Open3D statistical outlier removal).
2. Find "up": the supporting plane around the mask (:func:`estimate_support_plane`); its normal
   is the canonical y axis. Without a plane, each of the six signed principal axes of the points
   is tried as up.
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

Convention: ``p_cam = ||s|| R p_nocs + t`` (OpenCV camera frame, metres; NOCS y up).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import open3d as o3d
from priorpose.backends.base import Backend, ObservationBatch
from priorpose.core import CategoryPrior, Detection, ObjectPose, PoseStatus, RGBDFrame
from priorpose.errors import ConfigError
from priorpose.geometry import (
    closest_rotation_about_y,
    invert_similarity,
    rotation_about_axis,
    split_similarity,
)
from priorpose.observation import ObjectObservation
from scipy.spatial.transform import Rotation

from priorpose_geometric.support import SupportPlane, estimate_support_plane

__all__ = ["GeometricBackend", "GeometricConfig"]

_reg = o3d.pipelines.registration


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
        if not self.icp_distances or any(not d > 0 for d in self.icp_distances):
            raise ConfigError(f"icp_distances must be positive, got {self.icp_distances}")
        if int(self.min_points) < 4:
            raise ConfigError(f"min_points must be >= 4, got {self.min_points}")


class _Fit(NamedTuple):
    """One registered hypothesis: ``p_cam = scale R p_prior + t`` and its score terms."""

    R: np.ndarray
    t: np.ndarray
    scale: float
    score: float
    fitness: float
    rmse: float
    violation: float


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _frame_with_up(up: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """A rotation whose y column is ``up`` and whose z column is closest to ``towards``."""
    y = up / np.linalg.norm(up)
    z = towards - (towards @ y) * y
    if np.linalg.norm(z) < 1e-6:  # looking along the up axis: any horizontal direction
        z = np.cross(y, [1.0, 0.0, 0.0] if abs(y[0]) < 0.9 else [0.0, 1.0, 0.0])
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], 1)


class GeometricBackend(Backend):
    """Training-free pose estimation by registering the category prior; see the module doc.

    Args:
        priors: category -> prior (the ``BuildContext.priors``; the batch's priors are used
            when a batch brings them).
        config: the parameters.
        seed: seeds the point subsampling and Open3D's RANSAC.
    """

    name = "geometric"

    def __init__(self, priors: Mapping[str, CategoryPrior] | None = None,
                 config: GeometricConfig | None = None, seed: int = 0):
        self.priors = dict(priors or {})
        self.config = config or GeometricConfig()
        self.seed = int(seed)

    def estimate(self, batch: ObservationBatch) -> list[ObjectPose]:
        """One pose per object of the batch (objects are independent: a plain loop)."""
        o3d.utility.random.seed(self.seed)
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
        points = self._clean(obs.points)
        if len(points) < cfg.min_points:
            return ObjectPose.failure(
                category, PoseStatus.TOO_FEW_POINTS,
                f"{len(points)} usable points after cleaning (< {cfg.min_points})")

        plane = None
        if cfg.use_support_plane:
            plane = estimate_support_plane(frame, detection.mask, points, seed=self.seed)
        symmetric = prior.symmetry.kind == "continuous_y"
        model = np.asarray(prior.points, dtype=np.float64)
        lo, hi = model.min(0), model.max(0)
        model = model - (lo + hi) / 2  # NOCS origin = centre of the tight box
        extents = hi - lo

        target = _cloud(model)
        source = _cloud(points)
        tau = cfg.score_distance * float(np.linalg.norm(np.ptp(points, axis=0)))
        centroid = points.mean(0)
        towards_camera = -centroid / np.linalg.norm(centroid)

        ups = [plane.normal] if plane is not None else self._principal_axes(points)
        yaws = [0.0] if symmetric else np.arange(cfg.n_yaw) * 2 * np.pi / cfg.n_yaw
        best: _Fit | None = None
        for up in ups:
            base = _frame_with_up(up, towards_camera)
            for yaw in yaws:
                R0 = base @ rotation_about_axis("y", yaw)
                s0, t0 = self._initial_scale_and_centre(points, R0, extents, plane)
                fit = self._register(source, target, model, R0, t0, s0, points, frame,
                                     plane, tau)
                if best is None or fit.score > best.score:
                    best = fit
        assert best is not None

        R = best.R
        if symmetric:  # canonical representative: the z axis faces the camera
            R = closest_rotation_about_y(R, _frame_with_up(R[:, 1], -best.t))
        size = self._size(points, R, best.t, best.scale * extents, symmetric)
        # Polish: rigid ICP onto the prior stretched to that size, then measure the size again.
        R, t = self._polish(source, model * (size / extents), R, best.t, best.scale)
        if plane is not None:  # upright on the table: the canonical y axis is its normal
            R = Rotation.align_vectors([plane.normal], [R[:, 1]])[0].as_matrix() @ R
        size = self._size(points, R, t, size, symmetric)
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

    def _clean(self, points: np.ndarray) -> np.ndarray:
        """Finite, distinct points without statistical outliers, at most ``max_points``."""
        cfg = self.config
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = np.unique(pts[np.all(np.isfinite(pts), axis=1)], axis=0)
        if len(pts) > cfg.outlier_neighbors > 0:
            cloud, _ = _cloud(pts).remove_statistical_outlier(cfg.outlier_neighbors,
                                                              cfg.outlier_std_ratio)
            pts = np.asarray(cloud.points)
        if len(pts) > cfg.max_points:
            rng = np.random.default_rng(self.seed)
            pts = pts[rng.choice(len(pts), cfg.max_points, replace=False)]
        return pts

    @staticmethod
    def _principal_axes(points: np.ndarray) -> list[np.ndarray]:
        """The six signed principal axes of the points (up candidates without a plane)."""
        _, _, Vt = np.linalg.svd(points - points.mean(0), full_matrices=False)
        return [sign * axis for axis in Vt for sign in (1.0, -1.0)]

    @staticmethod
    def _initial_scale_and_centre(points: np.ndarray, R0: np.ndarray, extents: np.ndarray,
                                  plane: SupportPlane | None) -> tuple[float, np.ndarray]:
        """Metres per prior unit and the box centre (camera, m) for the rotation ``R0``."""
        local = points @ R0  # coordinates along the hypothesis' canonical axes
        observed = np.percentile(local, 99, axis=0) - np.percentile(local, 1, axis=0)
        scale = float(np.max(observed / np.maximum(extents, 1e-6)))
        if plane is not None:  # the height above the table is seen in full
            top = float(np.percentile(plane.height(points), 99))
            scale = max(top / max(float(extents[1]), 1e-6), 0.5 * scale)
        centroid = points.mean(0)
        view = centroid / np.linalg.norm(centroid)
        # the visible surface is the front of the object: the centre lies behind it
        depth_extent = scale * float(np.abs(R0.T @ view) @ extents)
        centre = centroid + 0.25 * depth_extent * view
        if plane is not None:  # stand the box on the table
            centre = centre + plane.normal * (scale * extents[1] / 2 - plane.height(centre))
        return scale, centre

    def _register(self, source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud,
                  model: np.ndarray, R0: np.ndarray, t0: np.ndarray, s0: float,
                  points: np.ndarray, frame: RGBDFrame, plane: SupportPlane | None,
                  tau: float) -> _Fit:
        """Scaled ICP of the observed points onto the prior from one hypothesis, and its score."""
        cfg = self.config
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, int(cfg.icp_iterations))
        # (a) Rigid ICP at the initial scale, observed -> prior (one-sided: the view shows one
        # side). The hypothesis maps prior -> camera by p -> s0 R0 p + t0, so ICP starts from
        # its inverse q -> (1/s0) R0^T (q - t0). Scale is left out here: fitting a scale from
        # one side only is degenerate (shrinking the observation always lowers its residuals).
        T = np.eye(4)
        T[:3, :3] = R0.T
        T[:3, 3] = -R0.T @ t0
        scaled_model = _cloud(s0 * model)
        rigid = _reg.TransformationEstimationPointToPoint(with_scaling=False)
        for dist in cfg.icp_distances[:-1]:
            T = _reg.registration_icp(source, scaled_model, dist * s0, T, rigid,
                                      criteria).transformation
        R, _, t = invert_similarity(*split_similarity(np.asarray(T)))
        scale = s0
        # (b) Scaled ICP of the model's camera-facing part onto the observation: both sides
        # now show the same surface, so the scale is well posed.
        posed = _cloud(scale * model @ R.T + t)
        radius = 100.0 * float(np.linalg.norm(t))
        _, visible = posed.hidden_point_removal(np.zeros(3), radius)
        if len(visible) >= 10:
            front = posed.select_by_index(visible)
            scaled = _reg.TransformationEstimationPointToPoint(with_scaling=True)
            T2 = np.eye(4)
            for dist in cfg.icp_distances[-2:]:
                T2 = _reg.registration_icp(front, source, dist * scale, T2, scaled,
                                           criteria).transformation
            Q2, c2, d2 = split_similarity(np.asarray(T2))
            R, scale, t = Q2 @ R, c2 * scale, c2 * Q2 @ t + d2

        posed = scale * model @ R.T + t
        dist = np.asarray(source.compute_point_cloud_distance(_cloud(posed)))
        inlier = dist < tau
        fitness = float(inlier.mean())
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if inlier.any() else tau
        violation = self._free_space_violation(posed, frame, plane, tau)
        score = fitness - 0.5 * rmse / tau - cfg.free_space_weight * violation
        return _Fit(R, t, scale, score, fitness, rmse, violation)

    @staticmethod
    def _free_space_violation(posed: np.ndarray, frame: RGBDFrame, plane: SupportPlane | None,
                              tau: float) -> float:
        """Fraction of posed model points the camera would see in front of the measured depth.

        A point in front of the depth at its pixel would have been observed (the ray passed
        through it), so it contradicts the frame; points behind the depth are just hidden.
        Points below the supporting plane count too (the table hides them from the camera).
        """
        z = posed[:, 2]
        front = z > 1e-6
        uv = frame.intrinsics.project(posed[front])
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
        depth = np.full(len(u), np.nan)
        depth[inside] = frame.depth[v[inside], u[inside]]
        known = np.isfinite(depth) & (depth > 0)
        seen_through = np.zeros(len(posed), dtype=bool)
        seen_through[np.flatnonzero(front)[known]] = z[front][known] < depth[known] - tau
        if plane is not None:
            seen_through |= plane.height(posed) < -tau
        return float(seen_through.mean())

    def _polish(self, source: o3d.geometry.PointCloud, model_metric: np.ndarray, R: np.ndarray,
                t: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Rigid ICP (finest two distances) of the observation onto a metric model at (R, t)."""
        cfg = self.config
        posed = _cloud(model_metric @ R.T + t)
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, int(cfg.icp_iterations))
        rigid = _reg.TransformationEstimationPointToPoint(with_scaling=False)
        T = np.eye(4)
        for dist in cfg.icp_distances[-2:]:
            T = _reg.registration_icp(source, posed, dist * scale, T, rigid,
                                      criteria).transformation
        A, _, b = invert_similarity(*split_similarity(np.asarray(T)))
        return A @ R, A @ t + b

    @staticmethod
    def _size(points: np.ndarray, R: np.ndarray, t: np.ndarray, size: np.ndarray,
              symmetric: bool) -> np.ndarray:
        """``(3,)`` metric extents: ``size`` (from the prior), or the observed extent on axes
        the view covers (at least 90 % of ``size``; at most 1.5 times it)."""
        local = (points - t) @ R  # metric, canonical axes
        observed = np.percentile(local, 99.5, axis=0) - np.percentile(local, 0.5, axis=0)
        covered = observed >= 0.9 * size
        size = np.where(covered, np.minimum(observed, 1.5 * size), size)
        if symmetric:
            size[0] = size[2] = max(size[0], size[2])
        return size
