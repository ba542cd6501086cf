"""Shape-to-observation registration and its score, shared by every pose search.

One object's cleaned observed points, a shape in NOCS units (the category prior or a backend's
reconstruction of the instance) and, when there is one, the table it stands on. A hypothesis
``(R, t, scale)`` (``p_cam = scale R p + t``, OpenCV camera frame, metres) is registered with
Open3D's ICP, coarse to fine:

1. rigid point-to-point of the observed points onto the scaled shape (one-sided: the view shows
   one side of the object; scale is left out because fitting it from one side is degenerate,
   shrinking the observation always lowers its residuals);
2. point-to-point with scaling of the shape's camera-facing part (Open3D hidden-point removal)
   onto the observation, where both clouds show the same surface and the scale is well posed.

A pose is scored by how well the shape explains the view: the fraction of observed points
within ``tau`` of the posed shape (fitness), their RMSE, and a visibility term: posed shape
points that would be seen in front of the measured depth, or below the table, contradict the
frame. ``tau`` is ``score_distance`` times the observed points' bounding-box diagonal, the same
for every hypothesis of an object, so scores of one object are comparable.

The geometric backend searches yaw hypotheses about the table normal with it; the ``align``
refiner searches around a backend's pose (:mod:`priorpose.refine.align`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import open3d as o3d

from priorpose.core.frame import RGBDFrame, depth_is_valid
from priorpose.core.pose import ObjectPose
from priorpose.errors import ConfigError
from priorpose.geometry.pose_update import invert_similarity, split_similarity
from priorpose.refine.support_plane import SupportPlane

__all__ = ["ShapeFitConfig", "ShapeFit", "ShapeAligner", "clean_points", "frame_with_up",
           "snap_up", "centred_on_box", "prior_shape_metric", "instance_points"]

_reg = o3d.pipelines.registration


@dataclass(frozen=True)
class ShapeFitConfig:
    """Registration and score parameters of :class:`ShapeAligner`.

    Attributes:
        icp_distances: coarse-to-fine ICP correspondence distances in shape units (a NOCS
            shape's box diagonal is about 1); the rigid stage uses all but the last, the scaled
            stage the last two.
        icp_iterations: ICP iterations per distance.
        score_distance: inlier distance ``tau`` of the score, as a fraction of the observed
            points' bounding-box diagonal.
        rmse_weight: weight of ``rmse / tau`` in the score.
        free_space_weight: weight of the visibility penalty in the score.
    """

    icp_distances: tuple[float, ...] = (0.15, 0.08, 0.04, 0.02)
    icp_iterations: int = 30
    score_distance: float = 0.04
    rmse_weight: float = 0.5
    free_space_weight: float = 1.0

    def __post_init__(self) -> None:
        dists = tuple(float(d) for d in self.icp_distances)
        if len(dists) < 2 or any(not d > 0 for d in dists):
            raise ConfigError(f"icp_distances must be >= 2 positive distances, got "
                              f"{self.icp_distances}")
        object.__setattr__(self, "icp_distances", dists)
        if int(self.icp_iterations) < 1:
            raise ConfigError(f"icp_iterations must be >= 1, got {self.icp_iterations}")
        if not self.score_distance > 0:
            raise ConfigError(f"score_distance must be > 0, got {self.score_distance}")

    @classmethod
    def of(cls, config: object) -> ShapeFitConfig:
        """The registration parameters of a component's config: its fields named as this
        class's (the others keep their defaults); validates them."""
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{n: getattr(config, n) for n in names if hasattr(config, n)})


class ShapeFit(NamedTuple):
    """A posed shape ``p_cam = scale R p + t`` and its score terms (higher score is better)."""

    R: np.ndarray
    t: np.ndarray
    scale: float
    score: float
    fitness: float
    rmse: float
    violation: float


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def clean_points(points: np.ndarray, max_points: int, outlier_neighbors: int = 20,
                 outlier_std_ratio: float = 2.0, seed: int = 0) -> np.ndarray:
    """``(K, 3)`` float64: the finite, distinct points without statistical outliers (Open3D),
    at most ``max_points`` (a random subset seeded by ``seed``)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = np.unique(pts[np.all(np.isfinite(pts), axis=1)], axis=0)
    if len(pts) > outlier_neighbors > 0:
        cloud, _ = _cloud(pts).remove_statistical_outlier(int(outlier_neighbors),
                                                          float(outlier_std_ratio))
        pts = np.asarray(cloud.points)
    if len(pts) > max_points:
        rng = np.random.default_rng(seed)
        pts = pts[rng.choice(len(pts), int(max_points), replace=False)]
    return pts


def frame_with_up(up: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation whose y column is ``up`` and whose z column is closest to ``towards``."""
    y = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    z = towards - (towards @ y) * y
    if np.linalg.norm(z) < 1e-6:  # looking along the up axis: any horizontal direction
        z = np.cross(y, [1.0, 0.0, 0.0] if abs(y[0]) < 0.9 else [0.0, 1.0, 0.0])
    z = z / np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], 1)


def snap_up(R: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``R`` turned minimally (about ``y x up``) so that its y column is ``up``.

    Rodrigues' formula for the turn taking the unit ``a = R[:, 1]`` to the unit ``b = up``:
    ``I + [v]x + [v]x^2 / (1 + a.b)`` with ``v = a x b``; half a turn about an axis normal
    to ``a`` when they are opposite.

    >>> R = snap_up(np.eye(3), np.array([0.0, 0.0, 1.0]))
    >>> bool(np.allclose(R[:, 1], [0, 0, 1]) and np.allclose(R[:, 0], [1, 0, 0]))
    True
    """
    R = np.asarray(R, dtype=np.float64)
    a = R[:, 1] / np.linalg.norm(R[:, 1])
    b = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: half a turn about any axis normal to a
        n = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        n /= np.linalg.norm(n)
        return (2.0 * np.outer(n, n) - np.eye(3)) @ R
    v = np.cross(a, b)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return (np.eye(3) + K + (K @ K) / (1.0 + c)) @ R


def centred_on_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(M, 3)`` points moved so that their tight box is centred on the origin, and its
    ``(3,)`` extents (the NOCS origin is the centre of the tight box)."""
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0), p.max(0)
    return p - (lo + hi) / 2, hi - lo


def prior_shape_metric(prior_points: np.ndarray, size: np.ndarray) -> np.ndarray:
    """``(M, 3)`` metres: the prior centred on its box and stretched per axis so that its
    extents equal ``size`` (the category's mean shape at a pose's size, canonical axes)."""
    centred, extents = centred_on_box(prior_points)
    return centred * (np.asarray(size, dtype=np.float64) / np.maximum(extents, 1e-9))


def instance_points(pose: ObjectPose, min_points: int = 4) -> np.ndarray | None:
    """``(K, 3)`` float64 NOCS: the finite rows of the pose's reconstruction
    (:attr:`ObjectPose.reconstruction`, which an older backend's ``extras["model_points"]``
    also fills), or None when it has none or fewer than ``min_points`` finite rows."""
    rec = pose.reconstruction
    return None if rec is None else rec.finite_points(min_points)


class _MovingNearest:
    """The nearest shape point of each query point within a distance, for query points that
    move a little from one ICP step to the next: exactly :meth:`cKDTree.query`'s answer
    (``distance_upper_bound``: strictly closer), from a few candidates per point.

    A refresh stores each point's ``k`` nearest shape points within twice the distance; every
    other shape point is then at least ``radius`` (the ``k``-th distance, or that bound where
    fewer were found) from where the point was. After the point moved by ``delta``, the best
    candidate is the nearest shape point (and "none within the distance" is the answer) when
    the smaller of its distance and the bound is below ``radius - delta``; points for which
    that cannot be certified are asked of the tree, and more than a quarter of the points
    moving that far starts a refresh. The registration then follows the same correspondences
    as with a tree query per step (up to exact ties between distinct shape points, where the
    tree's pick is its own), at a fraction of the cost (docs/refinement.md).
    """

    def __init__(self, tree: object, shape: np.ndarray, k: int = 8):
        self.tree, self.k = tree, min(int(k), len(shape))
        self.padded = np.vstack([shape, np.full((1, 3), np.inf)])  # index len(shape): none
        self.missing = len(shape)
        self.ref: np.ndarray | None = None

    def _refresh(self, x: np.ndarray, bound: float) -> None:
        reach = 2.0 * bound
        dk, jk = self.tree.query(x, k=self.k, distance_upper_bound=reach)
        dk, jk = dk.reshape(len(x), -1), jk.reshape(len(x), -1)
        self.ref, self.idx, self.bound = x.copy(), jk, bound
        self.cand = self.padded[jk]  # (N, k, 3)
        self.radius = np.where(np.isfinite(dk[:, -1]), dk[:, -1], reach)

    def _candidates(self, x: np.ndarray, bound: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(best distance, its index, unsure)`` among each point's candidates."""
        assert self.ref is not None
        delta = np.linalg.norm(x - self.ref, axis=1)
        diff = self.cand - x[:, None, :]
        dx, dy, dz = diff[..., 0], diff[..., 1], diff[..., 2]
        d2 = (dx * dx + dy * dy) + dz * dz  # summed in the tree's order: the same last bit
        rows = np.arange(len(x))
        a = d2.argmin(1)
        best = np.sqrt(d2[rows, a])
        # a margin of 1e-9 (shape units) against rounding at the certificate's edge
        sure = np.minimum(best, bound) < self.radius - delta - 1e-9
        return best, self.idx[rows, a], ~sure

    def query(self, x: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        """``(d (N,), j (N,))`` as ``tree.query(x, distance_upper_bound=bound)``."""
        if self.ref is None or len(x) != len(self.ref) or bound > self.bound:
            self._refresh(x, bound)
        best, j, unsure = self._candidates(x, bound)
        if unsure.mean() > 0.25:  # most moved too far: new candidates
            self._refresh(x, bound)
            best, j, unsure = self._candidates(x, bound)
        within = best < bound
        d = np.where(within, best, np.inf)
        j = np.where(within, j, self.missing)
        if unsure.any():
            d[unsure], j[unsure] = self.tree.query(x[unsure], distance_upper_bound=bound)
        return d, j


class ShapeAligner:
    """Registers and scores pose hypotheses of one object; see the module docstring.

    Args:
        points: ``(K, 3)`` cleaned observed points (camera frame, m; :func:`clean_points`).
        shape: ``(M, 3)`` the shape in its canonical frame (NOCS units).
        frame: the RGB-D frame (its depth and intrinsics give the visibility term).
        plane: the supporting plane, or None.
        config: registration and score parameters.
    """

    def __init__(self, points: np.ndarray, shape: np.ndarray, frame: RGBDFrame,
                 plane: SupportPlane | None, config: ShapeFitConfig | None = None):
        self.config = config or ShapeFitConfig()
        self.points = np.asarray(points, dtype=np.float64)
        self.shape = np.asarray(shape, dtype=np.float64)
        self.extents = np.ptp(self.shape, axis=0)
        self.frame = frame
        self.plane = plane
        self.source = _cloud(self.points)
        self._tree = None  # a KD-tree of the shape, built by the first align_upright
        #: score inlier distance (m), the same for every hypothesis of this object
        self.tau = self.config.score_distance * float(np.linalg.norm(np.ptp(self.points, axis=0)))

    def initial_scale_and_centre(self, R0: np.ndarray) -> tuple[float, np.ndarray]:
        """Metres per shape unit and the box centre (camera, m) for the rotation ``R0``, from
        the observed extents (the height above the table when there is one)."""
        extents = self.extents
        local = self.points @ R0  # coordinates along the hypothesis' canonical axes
        observed = np.percentile(local, 99, axis=0) - np.percentile(local, 1, axis=0)
        scale = float(np.max(observed / np.maximum(extents, 1e-6)))
        plane = self.plane
        if plane is not None:  # the height above the table is seen in full
            top = float(np.percentile(plane.height(self.points), 99))
            scale = max(top / max(float(extents[1]), 1e-6), 0.5 * scale)
        centroid = self.points.mean(0)
        view = centroid / np.linalg.norm(centroid)
        # the visible surface is the front of the object: the centre lies behind it
        depth_extent = scale * float(np.abs(R0.T @ view) @ extents)
        centre = centroid + 0.25 * depth_extent * view
        if plane is not None:  # stand the box on the table
            centre = centre + plane.normal * (scale * extents[1] / 2 - plane.height(centre))
        return scale, centre

    def register(self, R0: np.ndarray, t0: np.ndarray, s0: float,
                 distances: tuple[float, ...] | None = None, fit_scale: bool = True) -> ShapeFit:
        """Register the hypothesis ``(R0, t0, s0)`` (:meth:`align`) and score the result."""
        return self.evaluate(*self.align(R0, t0, s0, distances, fit_scale))

    def align(self, R0: np.ndarray, t0: np.ndarray, s0: float,
              distances: tuple[float, ...] | None = None, fit_scale: bool = True,
              ) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R, t, scale)``: the hypothesis ``(R0, t0, s0)`` registered, not scored.

        Args:
            R0, t0, s0: ``p_cam = s0 R0 p + t0``.
            distances: the coarse-to-fine distances (default ``config.icp_distances``).
            fit_scale: run the scaled stage (2); without it the scale stays ``s0``.
        """
        cfg = self.config
        dists = cfg.icp_distances if distances is None else tuple(distances)
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, int(cfg.icp_iterations))
        # (1) Rigid ICP, observed -> shape at scale s0. The hypothesis maps shape -> camera by
        # p -> s0 R0 p + t0, so ICP starts from its inverse q -> R0^T (q - t0) (scale kept in
        # the target cloud).
        T = np.eye(4)
        T[:3, :3] = R0.T
        T[:3, 3] = -R0.T @ t0
        scaled_shape = _cloud(s0 * self.shape)
        rigid = _reg.TransformationEstimationPointToPoint(with_scaling=False)
        for dist in (dists[:-1] if fit_scale else dists):
            T = _reg.registration_icp(self.source, scaled_shape, dist * s0, T, rigid,
                                      criteria).transformation
        R, _, t = invert_similarity(*split_similarity(np.asarray(T)))
        scale = float(s0)
        if fit_scale:
            # (2) Scaled ICP of the shape's camera-facing part onto the observation.
            posed = _cloud(scale * self.shape @ R.T + t)
            radius = 100.0 * float(np.linalg.norm(t))
            _, visible = posed.hidden_point_removal(np.zeros(3), radius)
            if len(visible) >= 10:
                front = posed.select_by_index(visible)
                scaled = _reg.TransformationEstimationPointToPoint(with_scaling=True)
                T2 = np.eye(4)
                for dist in dists[-2:]:
                    T2 = _reg.registration_icp(front, self.source, dist * scale, T2, scaled,
                                               criteria).transformation
                Q2, c2, d2 = split_similarity(np.asarray(T2))
                R, scale, t = Q2 @ R, c2 * scale, c2 * Q2 @ t + d2
        return R, t, scale

    def align_upright(self, R0: np.ndarray, t0: np.ndarray, s0: float, up: np.ndarray,
                      distances: tuple[float, ...] | None = None,
                      ) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R, t, s0)``: the hypothesis registered with its up axis held: ICP over a turn
        about ``up`` and a translation only (4 degrees of freedom), coarse to fine.

        For an object standing on the table (``R0``'s y axis already snapped to the table
        normal ``up``): a free rigid ICP against a shape that differs from the instance (a
        mean prior, a laptop's lid at another angle) tilts it to fit the difference, and
        snapping it upright again leaves the yaw and position fitted to the tilted pose.
        Point-to-point, one-sided as :meth:`align`'s rigid stage (each observed point's
        nearest shape point within the distance), each step the closed-form best turn about
        ``up`` through the matched centroids and the translation; at most
        ``icp_iterations`` steps per distance, stopping as Open3D's ICP does (relative change
        of fitness and RMSE at most 1e-6) or when the step is below 1e-7 (rad, m).
        """
        from scipy.spatial import cKDTree

        cfg = self.config
        dists = cfg.icp_distances if distances is None else tuple(distances)
        if self._tree is None:
            self._tree = cKDTree(self.shape)
        u = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
        # a basis (e1, e2) of the plane normal to u: turns about u are 2D rotations there
        e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        E = np.stack([e1, np.cross(u, e1)], 1)  # (3, 2)
        K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
        K2 = K @ K
        R, t = np.asarray(R0, dtype=np.float64).copy(), np.asarray(t0, dtype=np.float64).copy()
        Q = self.points
        Qe = Q @ E  # (K, 2) the observed points in the plane
        shape = float(s0) * self.shape
        nearest, n_iter = _MovingNearest(self._tree, self.shape), int(cfg.icp_iterations)
        for dist in dists:
            last_rmse, last_fit = -1.0, -1.0
            for _ in range(n_iter):
                d, j = nearest.query(((Q - t) @ R) / s0, dist)
                ok = d < np.inf
                n = int(np.count_nonzero(ok))
                if n < 3:
                    break
                # (means as sums / n: numpy's mean is that, without its per-call overhead)
                dk = d[ok]
                rmse, fit = math.sqrt((dk * dk).sum() / n), n / len(d)
                if abs(last_rmse - rmse) <= 1e-6 * last_rmse and abs(last_fit - fit) <= 1e-6:
                    break  # Open3D's criteria: fitness and RMSE no longer change
                last_rmse, last_fit = rmse, fit
                P = shape[j[ok]] @ R.T + t  # (n, 3) matched shape points, camera frame
                qe = Qe[ok]
                pc, qc = P.sum(0) / n, Q[ok].sum(0) / n
                a, b = (P - pc) @ E, qe - qe.sum(0) / n  # (n, 2) centred, in the plane
                theta = float(np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(),
                                         (a * b).sum()))
                Rt = np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * K2
                t_new = Rt @ (t - pc) + qc
                step = max(abs(theta), float(np.abs(t_new - t).max()))
                R, t = Rt @ R, t_new
                if step < 1e-7:
                    break
        return R, t, float(s0)

    def evaluate(self, R: np.ndarray, t: np.ndarray, scale: float) -> ShapeFit:
        """The score of the pose ``p_cam = scale R p + t`` as it is (nothing moved)."""
        cfg = self.config
        R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
        posed = float(scale) * self.shape @ R.T + t
        tau = self.tau
        dist = np.asarray(self.source.compute_point_cloud_distance(_cloud(posed)))
        inlier = dist < tau
        fitness = float(inlier.mean())
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if inlier.any() else tau
        violation = self.free_space_violation(posed)
        score = fitness - cfg.rmse_weight * rmse / tau - cfg.free_space_weight * violation
        return ShapeFit(R, t, float(scale), float(score), fitness, rmse, violation)

    def free_space_violation(self, posed: np.ndarray) -> float:
        """Fraction of ``(M, 3)`` posed shape points (camera, m) the camera would see in front
        of the measured depth, or that lie below the table.

        A point in front of the depth at its pixel would have been observed (the ray passed
        through it), so it contradicts the frame; points behind the depth are just hidden.
        Where the depth is missing (0 or NaN: a projector's shadow, a failed match, the
        occlusion hole of the registration to the colour camera) or the pixel is outside the
        image, nothing is known: such points neither count against the pose nor for it (the
        denominator is every posed point, whatever its pixel). A flying pixel (a depth
        between the two sides of an edge) counts as a measurement here: treating the frame's
        depth-edge outliers as unknown too moved 2 of 126 refined poses and no metric on the
        sensor val frames (docs/refinement.md); the observed points leave them out
        (``AlignConfig.edge_tolerance``).
        """
        frame, plane, tau = self.frame, self.plane, self.tau
        z = posed[:, 2]
        front = z > 1e-6
        uv = frame.intrinsics.project(posed[front])
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
        depth = np.full(len(u), np.nan)
        depth[inside] = frame.depth[v[inside], u[inside]]
        known = depth_is_valid(depth)  # missing depth (0, NaN) or outside the image: unknown
        seen_through = np.zeros(len(posed), dtype=bool)
        seen_through[np.flatnonzero(front)[known]] = z[front][known] < depth[known] - tau
        if plane is not None:
            seen_through |= plane.height(posed) < -tau
        return float(seen_through.mean())

    def polish(self, shape_metric: np.ndarray, R: np.ndarray, t: np.ndarray,
               scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Rigid ICP (finest two distances) of the observation onto a metric shape
        (``(M, 3)``, m, canonical axes) at ``(R, t)``; returns the new ``(R, t)``."""
        cfg = self.config
        posed = _cloud(shape_metric @ R.T + t)
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, int(cfg.icp_iterations))
        rigid = _reg.TransformationEstimationPointToPoint(with_scaling=False)
        T = np.eye(4)
        for dist in cfg.icp_distances[-2:]:
            T = _reg.registration_icp(self.source, posed, dist * scale, T, rigid,
                                      criteria).transformation
        A, _, b = invert_similarity(*split_similarity(np.asarray(T)))
        return A @ R, A @ t + b

    def measure_size(self, R: np.ndarray, t: np.ndarray, size: np.ndarray,
                     symmetric: bool) -> np.ndarray:
        """``(3,)`` metric extents: ``size``, or the observed extent on the axes the view covers
        (at least 90 % of ``size``; at most 1.5 times it). x and z are made equal for objects
        symmetric about y."""
        local = (self.points - t) @ R  # metric, canonical axes
        observed = np.percentile(local, 99.5, axis=0) - np.percentile(local, 0.5, axis=0)
        covered = observed >= 0.9 * size
        size = np.where(covered, np.minimum(observed, 1.5 * size), size)
        if symmetric:
            size[0] = size[2] = max(size[0], size[2])
        return size

    def measure_box(self, R: np.ndarray, t: np.ndarray, size: np.ndarray,
                    axes: tuple[int, ...] = (0, 1, 2), floor_gap_m: float = 0.0,
                    floor_pin: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(t, size)`` with the box re-measured on the canonical ``axes`` the view covers:
        there the size is the observed extent (as :meth:`measure_size`) and the centre the
        middle of the observed interval; other axes keep ``t`` and ``size``. All three axes
        for objects without a continuous symmetry; for a surface of revolution only its axis
        (``(1,)``): across it the observed interval is a chord, along it the height.

        ``floor_gap_m > 0`` with a support plane and ``R``'s up axis (canonical y) along its
        normal: where the lowest observed point is at most this (m) above the plane, the
        object stands on it and the bottom of its box is the plane, not the lowest point
        (the points just above the table are dropped before the registration, and the
        lowest are hidden by the object's own curve). ``floor_pin`` with it: where such an
        object's height is not covered (its top out of view or hidden), its box keeps its
        size and its bottom is put on the plane (else only a covered axis moves: the centre
        along an uncovered axis is the registration's, which can slide along a cylinder)."""
        local = (self.points - t) @ R  # metric, canonical axes
        lo, hi = np.percentile(local, 0.5, axis=0), np.percentile(local, 99.5, axis=0)
        plane = self.plane
        floor = None  # the plane along y from t, where the object stands on it
        if floor_gap_m > 0 and plane is not None and 1 in axes:
            cos = float(R[:, 1] @ plane.normal)
            if cos > 0.99:  # upright on it
                below = -float(plane.height(t[None])[0]) / cos
                if below <= lo[1] <= below + floor_gap_m:
                    lo[1] = floor = below
        extent = hi - lo
        short = extent < 0.9 * size  # the view does not cover the axis
        covered = ~short & (extent <= 1.5 * size) & np.isin(np.arange(3), axes)
        shift = np.where(covered, (lo + hi) / 2, 0.0)
        if floor_pin and floor is not None and short[1]:
            shift[1] = floor + size[1] / 2  # the bottom on the table, the size kept
        return t + R @ shift, np.where(covered, extent, size)
