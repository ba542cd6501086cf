"""The supporting plane (table) under an object, from the frame's depth around its mask.

Convention: OpenCV camera frame, metres. The plane is ``normal . p + offset = 0`` with the unit
normal pointing to the camera's side (``offset > 0``: the camera origin has positive height),
so for an object standing on it the normal is the object's canonical +y ("up").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from priorpose.core.frame import RGBDFrame, depth_is_valid, mask_window
from priorpose.geometry.plane import fit_plane_ransac, least_squares_plane, toward_origin

__all__ = ["SupportPlane", "estimate_support_plane", "refit_support_plane", "refit_plane",
           "plane_inlier_distance"]


@dataclass(frozen=True)
class SupportPlane:
    """A plane ``normal . p + offset = 0`` (camera frame, m) with the fraction of the
    surroundings it holds (``inlier_ratio``)."""

    normal: np.ndarray
    offset: float
    inlier_ratio: float

    def height(self, points_cam: np.ndarray) -> np.ndarray:
        """``(N,)`` signed distances (m) of ``(N, 3)`` points above the plane."""
        return np.asarray(points_cam) @ self.normal + self.offset

    def moved(self, R: np.ndarray, t: np.ndarray) -> SupportPlane:
        """The plane carried by the rigid motion ``p -> R p + t`` (e.g. into another camera
        frame): a point at height h above this plane is at height h above the result."""
        normal = np.asarray(R, dtype=np.float64) @ self.normal
        return SupportPlane(normal, float(self.offset - normal @ np.asarray(t, np.float64)),
                            self.inlier_ratio)


#: Pixels between the mask and the surroundings it is compared with (a 4-connected dilation).
_RING_GAP_PX = 3


def _surroundings(frame: RGBDFrame, mask: np.ndarray, object_points: np.ndarray, margin: float,
                  max_points: int, rng: np.random.Generator) -> np.ndarray | None:
    """``(K, 3)`` depth points around the mask (camera, m): the mask's box grown by ``margin``
    times its size on each side, minus the mask dilated by 3 px, within twice the object's
    extent of it, at most ``max_points`` (a random subset); None with fewer than 50."""
    box = mask_window(mask)
    if box is None or len(object_points) < 3:
        return None
    H, W = mask.shape
    (r0, r1), (c0, c1) = (box[0].start, box[0].stop), (box[1].start, box[1].stop)
    h, w = r1 - r0, c1 - c0
    y0, y1 = max(0, int(r0 - margin * h)), min(H, int(r1 + margin * h))
    x0, x1 = max(0, int(c0 - margin * w)), min(W, int(c1 + margin * w))
    # the ring: the window minus the dilated mask, with valid depth (computed on the window
    # only; the dilation on the mask's box grown by its reach, the only pixels it can touch)
    px = _RING_GAP_PX
    grown = np.zeros((y1 - y0, x1 - x0), dtype=bool)
    g0, g1 = max(y0, r0 - px), min(y1, r1 + px)
    f0, f1 = max(x0, c0 - px), min(x1, c1 + px)
    grown[g0 - y0:g1 - y0, f0 - x0:f1 - x0] = binary_dilation(mask[g0:g1, f0:f1], iterations=px)
    ring = ~grown & depth_is_valid(frame.depth[y0:y1, x0:x1])
    vs, us = np.nonzero(ring)
    vs, us = vs + y0, us + x0
    if vs.size < 50:
        return None
    if vs.size > max_points:
        pick = rng.choice(vs.size, max_points, replace=False)
        vs, us = vs[pick], us[pick]
    around = frame.intrinsics.backproject(us, vs, frame.depth[vs, us])
    centre = np.median(object_points, axis=0)
    extent = float(np.linalg.norm(np.ptp(object_points, axis=0)))
    around = around[np.linalg.norm(around - centre, axis=1) < 2.0 * extent + 0.02]
    return around if len(around) >= 50 else None


#: RANSAC draws of :func:`refit_plane`'s first pass (its band is mostly the table: 64 draws
#: miss a triple of table points with a chance below 1e-3 where half the band is the table).
_REFIT_DRAWS = 64
#: ... and the largest turn (cos of 25°) of that plane from the prediction: a plane turned
#: further is another object's side (where it outnumbers the table in the band), and the pass
#: falls back to least squares on the band (predictions are up to ~10° off on the first
#: tracked frames, before the camera's motion is known).
_REFIT_MAX_TURN_COS = float(np.cos(np.radians(25.0)))

#: Depth points less than this (m) above an object's support plane count as the table, not the
#: object: the default of :class:`~priorpose.refine.align.AlignConfig`'s ``min_height_m`` (which
#: the :class:`~priorpose.tracking.PoseTracker`'s own masks use too).
TABLE_HEIGHT_M = 0.006


def plane_inlier_distance(depth_m: float) -> float:
    """The plane inlier distance (m) at a depth (m): 3 mm, 5 mm per metre beyond 0.6 m (depth
    noise grows with distance)."""
    return max(0.003, 0.005 * float(depth_m))


def _inlier_threshold(object_points: np.ndarray) -> float:
    """:func:`plane_inlier_distance` at the object's median depth."""
    return plane_inlier_distance(float(np.median(object_points, axis=0)[2]))


def _supporting(normal: np.ndarray, offset: float, ratio: float, object_points: np.ndarray,
                threshold: float, min_inlier_ratio: float, touching: bool = True
                ) -> SupportPlane | None:
    """The plane oriented towards the camera, if it holds ``min_inlier_ratio`` of the
    surroundings and the object stands on it (on the camera's side and, when ``touching``,
    with its lowest points on it)."""
    if ratio < min_inlier_ratio:
        return None
    normal, offset = toward_origin(normal, offset)
    plane = SupportPlane(np.asarray(normal, dtype=np.float64), float(offset), float(ratio))
    heights = plane.height(object_points)
    top = float(np.percentile(heights, 98))
    if np.median(heights) <= 0 or top <= 0:
        return None  # the object is not on the camera side: a wall behind it, not a support
    if touching and float(np.percentile(heights, 2)) > max(0.25 * top, 2 * threshold):
        return None  # the object floats above this plane: not what it stands on
    return plane


def estimate_support_plane(
    frame: RGBDFrame,
    mask: np.ndarray,
    object_points: np.ndarray,
    *,
    margin: float = 0.6,
    max_points: int = 4000,
    min_inlier_ratio: float = 0.3,
    seed: int = 0,
) -> SupportPlane | None:
    """Fit the plane the object stands on, or None when the surroundings show no such plane.

    Depth pixels in the mask's box, grown by ``margin`` times its size on each side, minus a
    dilated mask, within twice the object's extent of it, are fitted by RANSAC
    (:func:`~priorpose.geometry.plane.fit_plane_ransac`, with its own generator). The plane
    is kept only when it holds ``min_inlier_ratio`` of those points, the object lies on its
    camera side and the object's lowest points touch it.

    Args:
        frame: the RGB-D frame.
        mask: ``(H, W)`` bool object mask.
        object_points: ``(N, 3)`` the object's observed points (camera frame, m, finite).
        margin: how far around the mask's box to look, as a fraction of the box size.
        max_points: subsample the surroundings to at most this many points.
        min_inlier_ratio: the smallest accepted fraction of plane inliers.
        seed: seed of the subsampling and the RANSAC draws (the plane is a function of the
            frame, the mask and the seed; no process-wide generator).
    """
    rng = np.random.default_rng(seed)
    around = _surroundings(frame, mask, object_points, margin, max_points, rng)
    if around is None:
        return None
    threshold = _inlier_threshold(object_points)
    fit = fit_plane_ransac(around, threshold, 300, rng)
    if fit is None:
        return None
    return _supporting(fit.normal, fit.offset, float(fit.inliers.mean()), object_points,
                       threshold, min_inlier_ratio)


def refit_support_plane(
    frame: RGBDFrame,
    mask: np.ndarray,
    object_points: np.ndarray,
    predicted: SupportPlane,
    *,
    capture: float = 3.0,
    capture_m: float = 0.02,
    margin: float = 0.6,
    max_points: int = 4000,
    min_inlier_ratio: float = 0.15,
    seed: int = 0,
) -> SupportPlane | None:
    """The plane the object stands on, refitted from a prediction instead of searched for.

    For a sequence: ``predicted`` is the last frame's plane carried into this frame (e.g. by
    the object's motion), off by what the camera moved since. The same surroundings as
    :func:`estimate_support_plane` are refitted by :func:`refit_plane` (the plane most of
    those within ``max(capture_m, capture x its inlier distance)`` of ``predicted`` hold,
    then least squares on those within ``capture`` inlier distances of it, then within one).
    The plane is kept when it holds ``min_inlier_ratio`` of the surroundings (15 %: the
    prediction, not the search, says it is the table; an object whose foot is hidden behind
    another has little table around it) and the object lies on its camera side; unlike
    the search, the object's lowest points need not touch it (the prediction says which plane
    it is, and the foot may be hidden in this view). None when a pass holds too few of the
    surroundings (then search with :func:`estimate_support_plane`).

    Args:
        frame, mask, object_points, margin, max_points, min_inlier_ratio, seed: as
            :func:`estimate_support_plane`.
        predicted: the expected plane (camera frame of ``frame``).
        capture: how far from ``predicted`` a point may lie to take part, in inlier distances
            ...
        capture_m: ... or in metres, whichever is more.
    """
    rng = np.random.default_rng(seed)
    around = _surroundings(frame, mask, object_points, margin, max_points, rng)
    if around is None:
        return None
    threshold = _inlier_threshold(object_points)
    fit = refit_plane(around, predicted, threshold, capture=capture, capture_m=capture_m,
                      min_inlier_ratio=min_inlier_ratio, seed=seed)
    if fit is None:
        return None
    # the prediction says which plane it is: the object's foot may be hidden this time
    return _supporting(fit.normal, fit.offset, fit.inlier_ratio, object_points, threshold,
                       min_inlier_ratio, touching=False)


def refit_plane(points: np.ndarray, predicted: SupportPlane, threshold: float, *,
                capture: float = 3.0, capture_m: float = 0.02, min_inlier_ratio: float = 0.15,
                min_points: int = 50, max_points: int = 4000, seed: int = 0
                ) -> SupportPlane | None:
    """The plane near ``predicted`` in ``(N, 3)`` points (m): the plane holding the most of
    those within ``max(capture_m, capture x threshold)`` of it (RANSAC, ``threshold``, 64
    draws of the generator ``seed``: the band can hold the foot of another object standing
    on the table, which a least-squares fit would tilt towards; least squares where that
    plane is turned more than 25° from the prediction), then least squares on those
    within ``capture`` x ``threshold`` of that fit, then within ``threshold``; oriented
    towards the camera (the origin). None when a pass holds fewer than ``min_points`` or
    ``min_inlier_ratio`` of the points. ``inlier_ratio`` of the result: the fraction within
    ``threshold``. At most ``max_points`` of the points are used (every k-th)."""
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[::max(1, -(-len(pts) // max_points))]
    normal, offset = np.asarray(predicted.normal, dtype=np.float64), float(predicted.offset)
    need = max(min_points, min_inlier_ratio * len(pts))
    # the widest band: the plane most of it holds, not another surface's foot in it
    band = pts[np.abs(pts @ normal + offset) < max(capture_m, capture * threshold)]
    if len(band) < need:
        return None
    fit = fit_plane_ransac(band, threshold, _REFIT_DRAWS, np.random.default_rng(seed))
    if fit is not None and abs(float(fit.normal @ normal)) >= _REFIT_MAX_TURN_COS:
        normal, offset = fit.normal, fit.offset
    else:  # none, or a neighbour's side that outnumbers the table in the band
        normal, offset = least_squares_plane(band)
    for reach in (capture * threshold, threshold):
        near = np.abs(pts @ normal + offset) < reach
        if near.sum() < need:
            return None
        normal, offset = least_squares_plane(pts[near])
    normal, offset = toward_origin(normal, offset)
    return SupportPlane(normal, offset, float((np.abs(pts @ normal + offset)
                                               < threshold).mean()))
