"""Class-agnostic tabletop segmentation: remove the supporting plane, cluster what is on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from priorpose.backends.base import Segmenter
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.errors import ConfigError, InvalidInputError
from priorpose.geometry.plane import fit_plane_ransac, toward_origin
from priorpose.plugin.registry import BuildContext

__all__ = ["TabletopSegmenter"]

#: A lower plane is looked for only where this share of the largest plane's points lies in the
#: step below it (a laptop's base: 14-35 %; under the table itself, depth noise: < 0.01 %).
_MIN_BELOW_SHARE = 0.05


@dataclass
class TabletopSegmenter(Segmenter):
    """RANSAC plane removal followed by Open3D DBSCAN clustering.

    The table is the lowest of the large planes of the depth: the largest plane found by
    RANSAC, or a plane just below it that holds a good share as many points (``max_step``,
    below); points more than ``min_height`` (m) above it on the camera's side and less than
    ``max_height`` are clustered with DBSCAN on a voxel grid, and every pixel is labelled by
    its nearest clustered voxel.

    Attributes:
        plane_threshold: RANSAC inlier distance (m).
        min_height, max_height: kept points' height range above the plane (m).
        voxel: voxel size (m) of the clustering grid.
        eps: DBSCAN neighbourhood radius (m).
        min_cluster_pixels: clusters with fewer pixels are dropped.
        max_extent: clusters larger than this (m, box diagonal) are dropped.
        max_depth: pixels farther than this (m) are ignored.
        max_step, max_step_turn_deg, min_step_share: the table is the lowest of the large
            planes: a plane up to ``max_step`` (m) below the largest one, within
            ``max_step_turn_deg`` of it and holding ``min_step_share`` as many depth points as
            the largest, replaces it, up to three steps down (a laptop's base taken for the
            table removed the laptop's lower half); ``max_step: 0`` turns it off.

    Raises:
        ConfigError: a parameter out of its range (the message names it).
    """

    plane_threshold: float = 0.008
    min_height: float = 0.006
    max_height: float = 0.6
    voxel: float = 0.006
    eps: float = 0.015
    min_cluster_pixels: int = 150
    max_extent: float = 0.8
    max_depth: float = 2.5
    max_step: float = 0.05
    max_step_turn_deg: float = 10.0
    min_step_share: float = 0.3
    seed: int = 0
    name: str = "tabletop"

    @classmethod
    def from_context(cls, context: BuildContext, plane_threshold: float = 0.008,
                     min_height: float = 0.006, max_height: float = 0.6, voxel: float = 0.006,
                     eps: float = 0.015, min_cluster_pixels: int = 150, max_extent: float = 0.8,
                     max_depth: float = 2.5, max_step: float = 0.05,
                     max_step_turn_deg: float = 10.0, min_step_share: float = 0.3
                     ) -> TabletopSegmenter:
        return cls(plane_threshold=plane_threshold, min_height=min_height,
                   max_height=max_height, voxel=voxel, eps=eps,
                   min_cluster_pixels=min_cluster_pixels, max_extent=max_extent,
                   max_depth=max_depth, max_step=max_step, max_step_turn_deg=max_step_turn_deg,
                   min_step_share=min_step_share, seed=context.seed)

    def __post_init__(self) -> None:
        for key in ("plane_threshold", "voxel", "eps", "max_extent", "max_depth"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < np.inf:
                raise ConfigError(f"tabletop {key} must be a positive number, got {v!r}")
        for key in ("min_height", "max_height", "max_step", "min_step_share"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < np.inf:
                raise ConfigError(f"tabletop {key} must be a number >= 0, got {v!r}")
        if not self.min_height < self.max_height:
            raise ConfigError(f"tabletop min_height ({self.min_height}) must be below "
                              f"max_height ({self.max_height})")
        v = self.max_step_turn_deg
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 90:
            raise ConfigError(f"tabletop max_step_turn_deg must be in [0, 90), got {v!r}")
        v = self.min_cluster_pixels
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ConfigError(f"tabletop min_cluster_pixels must be an integer >= 1, got {v!r}")

    def _lowest_support(self, pts: np.ndarray, n: np.ndarray, d: float, largest: int,
                        rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """The table under the largest plane ``(n, d)`` (``largest`` of ``pts`` within
        ``plane_threshold``): a large flat object close to the camera (a laptop's base, 1.5-2
        cm high, a third of the image) holds about as many points as the table, and the
        largest plane can be it, or a compromise tilted through it and the table, which then
        removes the object as table. While a plane within ``max_step`` below the current one
        and within ``max_step_turn_deg`` of it holds ``min_step_share`` as many points as the
        largest, that lower plane is the table (objects stand on the table; nothing large lies
        just under it)."""
        for _ in range(3):
            h = pts @ n + d
            below = pts[(h < -self.plane_threshold) & (h > -self.max_step)]
            if len(below) < max(3, _MIN_BELOW_SHARE * largest):
                break  # depth noise under the table, not a table under a plane
            low = fit_plane_ransac(below, self.plane_threshold, 100, rng)
            if low is None:
                break
            m, e = toward_origin(low.normal, low.offset)
            held = int((np.abs(pts @ m + e) < self.plane_threshold).sum())
            if (m @ n < np.cos(np.radians(self.max_step_turn_deg))
                    or held < self.min_step_share * largest):
                break
            n, d = m, e
        return n, d

    def segment(self, frame: RGBDFrame) -> list[Detection]:
        """Class-agnostic detections (``category=None``), largest first."""
        if not isinstance(frame, RGBDFrame):
            raise InvalidInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        valid = frame.valid_depth & (frame.depth < self.max_depth)
        vs, us = np.nonzero(valid)
        if vs.size < 100:
            return []
        pts = frame.intrinsics.backproject(us, vs, frame.depth[vs, us])
        rng = np.random.default_rng(self.seed)
        sample = pts[::4]
        fit = fit_plane_ransac(sample, self.plane_threshold, 300, rng)
        if fit is None or fit.inliers.mean() < 0.05:
            return []
        n, d = toward_origin(fit.normal, fit.offset)
        n, d = self._lowest_support(sample, n, d, int(fit.inliers.sum()), rng)
        height = pts @ n + d
        above = (height > self.min_height) & (height < self.max_height)
        if above.sum() < self.min_cluster_pixels:
            return []
        obj_pts = pts[above]
        grid = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj_pts))
        grid = grid.voxel_down_sample(self.voxel)
        gpts = np.asarray(grid.points)
        labels = np.asarray(grid.cluster_dbscan(eps=self.eps, min_points=4))
        keep = labels >= 0
        if not keep.any():
            return []
        tree = cKDTree(gpts[keep])
        dist, nn = tree.query(obj_pts, distance_upper_bound=2 * self.eps)
        pix_label = np.full(len(obj_pts), -1)
        hit = np.isfinite(dist)
        pix_label[hit] = labels[keep][nn[hit]]
        ov, ou = vs[above], us[above]
        detections = []
        for lab in np.unique(pix_label[pix_label >= 0]):
            sel = pix_label == lab
            if sel.sum() < self.min_cluster_pixels:
                continue
            cp = obj_pts[sel]
            if np.linalg.norm(cp.max(0) - cp.min(0)) > self.max_extent:
                continue
            mask = np.zeros(frame.depth.shape, dtype=bool)
            mask[ov[sel], ou[sel]] = True
            detections.append(Detection(mask, None, 1.0))
        detections.sort(key=lambda det: -int(det.mask.sum()))
        return detections
