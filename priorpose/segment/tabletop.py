"""Class-agnostic tabletop segmentation: remove the supporting plane, cluster what is on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from priorpose.backends.base import Segmenter
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.errors import InvalidInputError
from priorpose.geometry.plane import fit_plane_ransac
from priorpose.plugin.registry import BuildContext

__all__ = ["TabletopSegmenter"]


@dataclass
class TabletopSegmenter(Segmenter):
    """RANSAC plane removal followed by Open3D DBSCAN clustering.

    The largest plane of the depth (the table) is found by RANSAC; points more than
    ``min_height`` (m) above it on the camera's side and less than ``max_height`` are clustered
    with DBSCAN on a voxel grid, and every pixel is labelled by its nearest clustered voxel.

    Attributes:
        plane_threshold: RANSAC inlier distance (m).
        min_height, max_height: kept points' height range above the plane (m).
        voxel: voxel size (m) of the clustering grid.
        eps: DBSCAN neighbourhood radius (m).
        min_cluster_pixels: clusters with fewer pixels are dropped.
        max_extent: clusters larger than this (m, box diagonal) are dropped.
        max_depth: pixels farther than this (m) are ignored.
    """

    plane_threshold: float = 0.008
    min_height: float = 0.006
    max_height: float = 0.6
    voxel: float = 0.006
    eps: float = 0.015
    min_cluster_pixels: int = 150
    max_extent: float = 0.8
    max_depth: float = 2.5
    seed: int = 0
    name: str = "tabletop"

    @classmethod
    def from_context(cls, context: BuildContext, plane_threshold: float = 0.008,
                     min_height: float = 0.006, max_height: float = 0.6, voxel: float = 0.006,
                     eps: float = 0.015, min_cluster_pixels: int = 150, max_extent: float = 0.8,
                     max_depth: float = 2.5) -> TabletopSegmenter:
        return cls(plane_threshold, min_height, max_height, voxel, eps, min_cluster_pixels,
                   max_extent, max_depth, context.seed)

    def segment(self, frame: RGBDFrame) -> list[Detection]:
        """Class-agnostic detections (``category=None``), largest first."""
        if not isinstance(frame, RGBDFrame):
            raise InvalidInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        valid = frame.valid_depth & (frame.depth < self.max_depth)
        vs, us = np.nonzero(valid)
        if vs.size < 100:
            return []
        pts = frame.intrinsics.backproject(us, vs, frame.depth[vs, us])
        fit = fit_plane_ransac(pts[::4], self.plane_threshold, 300,
                               np.random.default_rng(self.seed))
        if fit is None or fit.inliers.mean() < 0.05:
            return []
        n, d = fit.normal, fit.offset
        if d < 0:  # orient the normal towards the camera (origin on the positive side)
            n, d = -n, -d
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
