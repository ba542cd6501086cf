"""The Open3D ICP refiner: small corrections of (R, t, s) that are kept only when they help.

For each object the model points (the backend's reconstruction ``pose.reconstruction``, else
the category prior stretched to the pose's size) are placed in the camera frame by the current
pose. The observed points are then registered onto them with Open3D's ICP, coarse to fine:
point-to-plane with a robust kernel (normals estimated on the model) and/or point-to-point with
scale estimation. The observation is one side of the object, so the registration is one-sided:
every observed point looks for a model point, not the other way round.

The result ``T`` maps observed points onto the model; the object is moved by its inverse
``p -> a A p + b``, so the pose becomes ``R' = A R``, ``t' = a A t + b``, ``s' = a s``
(see :mod:`priorpose.geometry.pose_update`). Objects symmetric about canonical y keep the rotation about
y closest to the input rotation.

What may change (``rotation``, ``with_scale``): by default the translation only
(``rotation="none"``, ``with_scale=False``); ``"auto"`` frees rotation and scale when the pose
carries the instance's shape (``pose.reconstruction``, e.g. PriorPose) and keeps them against
the category prior; ``"full"`` always frees them. A prior is a mean shape: ICP against it tilts
the y axis and rescales the object to fit the shape mismatch, and the fit statistics below
improve while the pose gets worse; the shipped PriorPose model's reconstruction is not yet
accurate enough either (full ICP lowered its 10deg2cm by 1.9 points; measured in
docs/refinement.md), hence the translation-only default. Restricted updates keep Open3D's
correspondences and re-solve the allowed part in closed form
(:func:`~priorpose.geometry.pose_update.fit_similarity_about_axis`).

Acceptance (both poses measured the same way, on the cleaned observed points, with one metric
correspondence threshold taken from the input pose's size): the refined pose is kept only when
its fitness is at least ``min_fitness``, it does not lose more than ``fitness_tolerance`` of
fitness, its inlier RMSE is lower by at least ``min_rmse_gain`` (relative) -- or its fitness is
higher by ``min_fitness_gain`` with an RMSE that is not worse -- and the rotation, translation and
scale changes are within bounds. Otherwise the input pose is returned unchanged with
``extras["refine"] = {"accepted": False, "reason": ...}``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import open3d as o3d

from priorpose.backends.base import ObservationBatch, Refiner
from priorpose.core.pose import ObjectPose
from priorpose.core.prior import CategoryPrior
from priorpose.errors import ConfigError
from priorpose.geometry import geodesic_angle_deg
from priorpose.geometry.pose_update import (
    closest_rotation_about_y,
    fit_similarity_about_axis,
    invert_similarity,
    split_similarity,
)
from priorpose.refine.shape_fit import instance_points, prior_shape_metric

__all__ = ["IcpRefiner", "IcpRefinerConfig", "model_points_cam"]

_reg = o3d.pipelines.registration

Method = Literal["point_to_plane", "point_to_point", "both"]
Kernel = Literal["tukey", "huber", "none"]
RotationMode = Literal["auto", "full", "about_y", "none"]


@dataclass(frozen=True)
class IcpRefinerConfig:
    """Parameters of :class:`IcpRefiner`; distances are fractions of the object's ``||s||``.

    Attributes:
        method: ``"point_to_plane"`` (rigid, robust kernel), ``"point_to_point"`` (scale
            estimated when ``with_scale``) or ``"both"`` (at each distance a point-to-point pass,
            which fixes the scale, then a robust point-to-plane pass).
        with_scale: estimate a scale factor (point-to-point passes and the restricted re-solve):
            True, False, or ``"auto"``: True when the pose carries the instance's shape
            (``pose.reconstruction``), False against the category prior (a mean shape: its
            scale fit mostly absorbs the shape mismatch; measured in docs/refinement.md).
        robust_kernel: ``"tukey"``, ``"huber"`` or ``"none"`` for the point-to-plane passes.
        kernel_k: the kernel's ``k`` as a fraction of each pass's correspondence distance.
        distances: coarse-to-fine maximum correspondence distances (fractions of ``||s||``).
        iterations: ICP iterations per pass.
        eval_distance: correspondence threshold of the before/after fitness and RMSE.
        min_fitness: the refined pose's fitness must reach this.
        fitness_tolerance: fitness may drop by at most this much.
        min_rmse_gain: relative RMSE decrease that counts as an improvement (0.02 = 2 %).
        min_fitness_gain: fitness increase that counts as an improvement (RMSE not worse).
        rotation: which rotation update is allowed. ``"full"``: any (Open3D's estimate);
            ``"about_y"``: only a turn about the input pose's canonical y axis (none for
            ``continuous_y`` symmetric categories), so the y axis is kept; ``"none"``: rotation
            kept. Restricted modes run the same Open3D ICP for the correspondences, then re-solve
            (turn about y,) translation and scale in closed form on them
            (:func:`~priorpose.geometry.pose_update.fit_similarity_about_axis`), re-associating up to
            ``iterations`` times. ``"auto"``: ``"full"`` when the pose carries the instance's
            shape (``pose.reconstruction``), else ``"none"`` -- against the category prior
            (a mean shape) a free rotation tilts the object to fit the shape mismatch, and even a
            turn about y does more harm than good (measured in docs/refinement.md).
        max_rotation_deg: largest accepted rotation change (degrees).
        max_translation: largest accepted translation change (fraction of ``||s||``).
        max_scale_change: largest accepted ``|s'/s - 1|``.
        min_points: fewer cleaned observed points than this skips the object.
        min_planarity: smallest/largest principal standard deviation of the observed points
            below which the observation counts as a flat patch (ICP slides on it) and is skipped.
        normal_radius: normal-estimation radius on the model (fraction of ``||s||``).
        outlier_neighbors, outlier_std_ratio: Open3D statistical outlier removal on the
            observation (``outlier_neighbors=0`` disables it).
    """

    method: Method = "both"
    with_scale: bool | Literal["auto"] = False
    robust_kernel: Kernel = "tukey"
    kernel_k: float = 0.5
    distances: tuple[float, ...] = (0.1, 0.05, 0.025)
    iterations: int = 30
    eval_distance: float = 0.03
    min_fitness: float = 0.6
    fitness_tolerance: float = 0.02
    min_rmse_gain: float = 0.02
    min_fitness_gain: float = 0.05
    rotation: RotationMode = "none"
    max_rotation_deg: float = 20.0
    max_translation: float = 0.3
    max_scale_change: float = 0.25
    min_points: int = 30
    min_planarity: float = 0.03
    normal_radius: float = 0.08
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.5

    def __post_init__(self) -> None:
        choices = {
            "method": ("point_to_plane", "point_to_point", "both"),
            "robust_kernel": ("tukey", "huber", "none"),
            "rotation": ("auto", "full", "about_y", "none"),
            "with_scale": (True, False, "auto"),
        }
        for key, valid in choices.items():
            if getattr(self, key) not in valid:
                raise ConfigError(f"{key} {getattr(self, key)!r} is not valid. Valid: {list(valid)}")
        dists = tuple(float(d) for d in self.distances)
        if not dists or any(not d > 0 for d in dists):
            raise ConfigError(f"distances must be positive fractions of ||s||, got {self.distances}")
        object.__setattr__(self, "distances", dists)
        if int(self.iterations) < 1:
            raise ConfigError(f"iterations must be >= 1, got {self.iterations}")


def model_points_cam(pose: ObjectPose, prior: CategoryPrior | None) -> np.ndarray | None:
    """``(M, 3)`` model points placed in the camera frame (m) by ``pose``.

    Uses the finite points of ``pose.reconstruction`` (NOCS, mapped with ``||s|| R p + t``)
    when present; otherwise the prior, centred on its box and stretched per axis so that its
    extents equal ``pose.size``, then ``R p + t``. None when neither gives finite points.
    """
    mp = instance_points(pose)
    if mp is not None:
        return pose.nocs_to_cam(mp)
    if prior is None:
        return None
    return prior_shape_metric(prior.points, pose.size) @ pose.rotation.T + pose.translation


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _fit(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud,
         dist: float) -> tuple[float, float]:
    r = _reg.evaluate_registration(source, target, dist, np.eye(4))
    return float(r.fitness), float(r.inlier_rmse)


class IcpRefiner(Refiner):
    """Refine poses by Open3D ICP against the observed points; see the module docstring."""

    name = "icp"

    def __init__(self, config: IcpRefinerConfig | None = None):
        self.config = config or IcpRefinerConfig()

    def refine(self, batch: ObservationBatch, poses: list[ObjectPose]) -> list[ObjectPose]:
        """One pose per batch item: refined where accepted, else the input pose (with a reason)."""
        out = []
        for i, pose in enumerate(poses):
            t0 = time.perf_counter()
            obs = batch.observations[i].points if i < len(batch.observations) else None
            prior = batch.priors[i] if i < len(batch.priors) else None
            try:
                new_pose, info = self._refine_one(pose, obs, prior)
            except Exception as e:  # a refiner must never turn a pose into an error
                new_pose, info = pose, {"accepted": False, "reason": f"failed: {e}"}
            info["ms"] = (time.perf_counter() - t0) * 1e3
            out.append(new_pose.replace(extras={**pose.extras, "refine": info}))
        return out

    def _refine_one(self, pose: ObjectPose, obs: np.ndarray | None,
                    prior: CategoryPrior | None) -> tuple[ObjectPose, dict[str, Any]]:
        cfg = self.config

        def reject(reason: str, **more: Any) -> tuple[ObjectPose, dict[str, Any]]:
            return pose, {"accepted": False, "reason": reason, **more}

        if not pose.ok:
            return reject(f"input pose is not ok ({pose.status.value})")
        scale = pose.scale
        if not scale > 0:
            return reject("input pose has zero size")
        if obs is None:
            return reject("no observation")
        pts = np.asarray(obs, dtype=np.float64).reshape(-1, 3)
        pts = np.unique(pts[np.all(np.isfinite(pts), axis=1)], axis=0)  # drop NaNs and repeats
        if len(pts) < cfg.min_points:
            return reject(f"too few observed points ({len(pts)} < {cfg.min_points})")
        source = _cloud(pts)
        if cfg.outlier_neighbors > 0 and len(pts) > cfg.outlier_neighbors:
            source, _ = source.remove_statistical_outlier(cfg.outlier_neighbors,
                                                          cfg.outlier_std_ratio)
            if len(source.points) < cfg.min_points:
                return reject(f"too few points after outlier removal ({len(source.points)})")
        pts = np.asarray(source.points)
        sd = np.linalg.svd(pts - pts.mean(0), compute_uv=False) / np.sqrt(len(pts))
        if sd[2] < cfg.min_planarity * sd[0]:
            return reject(f"observation is a flat patch (spread ratio {sd[2] / sd[0]:.3f})")

        model = model_points_cam(pose, prior)
        if model is None:
            return reject("no model points and no prior")
        target = _cloud(model)
        target.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius * scale, max_nn=30)
        )

        eval_dist = cfg.eval_distance * scale
        fit0, rmse0 = _fit(source, target, eval_dist)
        instance = instance_points(pose) is not None
        mode = ("full" if instance else "none") if cfg.rotation == "auto" else cfg.rotation
        with_scale = instance if cfg.with_scale == "auto" else bool(cfg.with_scale)
        T = self._register(source, target, scale, with_scale)
        if mode != "full":
            symmetric = prior is not None and prior.symmetry.kind == "continuous_y"
            axis = None if mode == "none" or symmetric else pose.rotation[:, 1]
            T = self._restrict(source, target, T, axis, cfg.distances[-1] * scale, with_scale)
        Q, c, d = split_similarity(T)
        A, a, b = invert_similarity(Q, c, d)
        R1 = A @ pose.rotation
        if prior is not None and prior.symmetry.kind == "continuous_y":
            R1 = closest_rotation_about_y(R1, pose.rotation)
        t1 = a * A @ pose.translation + b
        refined = pose.replace(rotation=R1, translation=t1, size=a * pose.size)

        fit1, rmse1 = _fit(source, _cloud(model_points_cam(refined, prior)), eval_dist)
        d_rot = geodesic_angle_deg(pose.rotation, R1)
        d_t = float(np.linalg.norm(t1 - pose.translation))
        d_s = abs(a - 1.0)
        info: dict[str, Any] = {
            "fitness_before": fit0, "fitness_after": fit1,
            "rmse_before_m": rmse0, "rmse_after_m": rmse1,
            "rotation_change_deg": d_rot, "translation_change_m": d_t, "scale_change": d_s,
            "n_points": len(pts), "rotation_mode": mode, "with_scale": with_scale,
        }
        if fit1 < cfg.min_fitness:
            return reject(f"fitness {fit1:.3f} below min_fitness {cfg.min_fitness}", **info)
        if d_rot > cfg.max_rotation_deg:
            return reject(f"rotation change {d_rot:.1f} deg exceeds {cfg.max_rotation_deg}", **info)
        if d_t > cfg.max_translation * scale:
            return reject(f"translation change {d_t * 1e3:.1f} mm exceeds "
                          f"{cfg.max_translation * scale * 1e3:.1f} mm", **info)
        if d_s > cfg.max_scale_change:
            return reject(f"scale change {d_s:.3f} exceeds {cfg.max_scale_change}", **info)
        rmse_gain = rmse1 <= (1.0 - cfg.min_rmse_gain) * rmse0 and \
            fit1 >= fit0 - cfg.fitness_tolerance
        fit_gain = fit1 >= fit0 + cfg.min_fitness_gain and rmse1 <= rmse0
        if not (rmse_gain or fit_gain):
            return reject("no measurable improvement", **info)
        return refined, {"accepted": True, "reason": "improved", **info}

    def _register(self, source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud,
                  scale: float, with_scale: bool) -> np.ndarray:
        """``(4, 4)`` similarity moving the observed points onto the posed model."""
        cfg = self.config
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, int(cfg.iterations))
        point = _reg.TransformationEstimationPointToPoint(with_scaling=with_scale)
        T = np.eye(4)
        for frac in cfg.distances:  # coarse to fine
            dist = frac * scale
            if cfg.method in ("point_to_point", "both"):
                T = _reg.registration_icp(source, target, dist, T, point, criteria).transformation
            if cfg.method in ("point_to_plane", "both"):
                plane = _reg.TransformationEstimationPointToPlane(self._kernel(cfg.kernel_k * dist))
                T = _reg.registration_icp(source, target, dist, T, plane, criteria).transformation
        return np.asarray(T)

    def _restrict(self, source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud,
                  T: np.ndarray, axis: np.ndarray | None, dist: float,
                  with_scale: bool) -> np.ndarray:
        """``T`` re-solved with its rotation restricted to turns about ``axis`` (None: identity).

        Correspondences are Open3D's (``evaluate_registration`` within ``dist`` at the current
        estimate, starting from the unrestricted ICP result); the constrained similarity is fitted
        in closed form on them, and this repeats until the correspondences settle.
        """
        src, tgt = np.asarray(source.points), np.asarray(target.points)
        with_scale = with_scale and self.config.method != "point_to_plane"
        T_fit = T
        for _ in range(int(self.config.iterations)):
            corr = np.asarray(_reg.evaluate_registration(source, target, dist, T_fit).correspondence_set)
            if len(corr) < 3:
                break
            Q, c, d = fit_similarity_about_axis(src[corr[:, 0]], tgt[corr[:, 1]], axis, with_scale)
            T_new = np.eye(4)
            T_new[:3, :3], T_new[:3, 3] = c * Q, d
            done = np.abs(T_new - T_fit).max() < 1e-7 and T_fit is not T
            T_fit = T_new
            if done:
                break
        if T_fit is T:  # no correspondences at all: keep the pose rather than trust a tilt
            return np.eye(4)
        return T_fit

    def _kernel(self, k: float) -> _reg.RobustKernel:
        if self.config.robust_kernel == "tukey":
            return _reg.TukeyLoss(k=k)
        if self.config.robust_kernel == "huber":
            return _reg.HuberLoss(k=k)
        return _reg.L2Loss()
