"""A tracked object's own mask on the frames without detections, and the table it is cut
from."""

from __future__ import annotations

import numpy as np

from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose
from priorpose.refine.support_plane import (
    SupportPlane,
    estimate_support_plane,
    plane_inlier_distance,
    refit_plane,
    refit_support_plane,
)
from priorpose.tracking.state import Track, projected_box

__all__ = ["own_masks", "carried_plane", "BOX_MARGIN", "BOX_MARGIN_M"]

#: An own mask is the predicted box grown by this fraction of its size on each side ...
BOX_MARGIN = 0.1
#: ... plus this (m).
BOX_MARGIN_M = 0.01
#: The refit of a carried table takes the window's points within twice this (m) of it.
_TABLE_REACH_M = 0.02


def carried_plane(tr: Track, predicted: dict[int, ObjectPose], neighbours: list[Track]
                  ) -> SupportPlane | None:
    """The table under ``tr`` predicted in this frame (camera frame): its own plane moved by
    its prediction; without one, the plane of the nearest of ``neighbours`` (tracks with a
    plane and a prediction) moved by that one's prediction, where ``tr``'s predicted centre
    lies above it by at most its box diagonal (an object standing on it with its foot hidden,
    not one held above it or standing on something else); else None."""
    hyp = predicted[tr.id]
    if tr.plane is not None:
        return tr.plane.moved(hyp.rotation, hyp.translation)
    others = [o for o in neighbours if o is not tr and o.plane is not None and o.id in predicted]
    if not others:
        return None
    near = min(others, key=lambda o: float(np.linalg.norm(o.pose.translation
                                                           - tr.pose.translation)))
    h = predicted[near.id]
    assert near.plane is not None
    plane = near.plane.moved(h.rotation, h.translation)
    above = float(plane.height(hyp.translation[None])[0])
    return plane if 0.0 < above <= float(np.linalg.norm(hyp.size)) else None


def own_masks(frame: RGBDFrame, tracks: list[Track], predicted: dict[int, ObjectPose],
              neighbours: list[Track], min_points: int, min_height_m: float, seed: int = 0
              ) -> dict[int, tuple[np.ndarray, SupportPlane | None, np.ndarray]]:
    """``{track id: (mask, table plane, observed centre)}`` for the tracks whose grown
    predicted box holds at least ``min_points`` depth pixels above the table.

    Each track takes the pixels whose depth point lies inside its predicted box grown by
    :data:`BOX_MARGIN` + :data:`BOX_MARGIN_M` on each side; where grown boxes overlap, a pixel
    goes to the box it lies deeper inside (in box units); pixels less than ``min_height_m``
    above the table are left out, the table being the carried plane (:func:`carried_plane`)
    refitted by least squares on the window's points outside the box (a RANSAC search where
    the track has none)."""
    K = frame.intrinsics
    wins: dict[int, tuple[int, int, int, int]] = {}
    norms: dict[int, np.ndarray] = {}
    points: dict[int, np.ndarray] = {}
    around: dict[int, np.ndarray] = {}
    for i, tr in enumerate(tracks):
        hyp = predicted[tr.id]
        grown = hyp.size * (1 + 2 * BOX_MARGIN) + 2 * BOX_MARGIN_M
        box = projected_box(frame, hyp.replace(size=grown))
        if box is None:
            continue
        x0, y0, x1, y1 = (int(v) for v in box)
        x1, y1 = x1 + 1, y1 + 1
        d = frame.depth[y0:y1, x0:x1].astype(np.float32)
        valid = np.isfinite(d) & (d > 0)
        d = np.where(valid, d, np.float32(0))
        u = (np.arange(x0, x1, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
        v = (np.arange(y0, y1, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
        xyz = (u[None, :] * d, v[:, None] * d, d)
        R, t = hyp.rotation.astype(np.float32), hyp.translation.astype(np.float32)
        limit = (grown / np.maximum(hyp.size, 1e-4)).astype(np.float32)
        half = np.maximum(hyp.size / 2, 1e-4).astype(np.float32)
        norm = np.zeros(d.shape, dtype=np.float32)
        inside = valid
        for k in range(3):
            a = np.abs((xyz[0] - t[0]) * R[0, k] + (xyz[1] - t[1]) * R[1, k]
                       + (xyz[2] - t[2]) * R[2, k]) / half[k]
            inside = inside & (a <= limit[k])
            np.maximum(norm, a, out=norm)
        norms[i] = np.where(inside, norm, np.float32(np.inf))
        wins[i], points[i] = (x0, y0, x1, y1), np.stack(xyz, -1)
        around[i] = valid & (norm > 1)  # outside the object's box: table candidates
    owned = {i: np.isfinite(n) for i, n in norms.items()}
    for i in norms:
        for j in norms:
            if j == i:
                continue
            (a0, b0, a1, b1), (c0, d0, c1, d1) = wins[i], wins[j]
            X0, Y0, X1, Y1 = max(a0, c0), max(b0, d0), min(a1, c1), min(b1, d1)
            if X0 >= X1 or Y0 >= Y1:
                continue
            ni = norms[i][Y0 - b0:Y1 - b0, X0 - a0:X1 - a0]
            nj = norms[j][Y0 - d0:Y1 - d0, X0 - c0:X1 - c0]
            lose = (nj < ni) | ((nj == ni) & (j < i) & np.isfinite(ni))
            owned[i][Y0 - b0:Y1 - b0, X0 - a0:X1 - a0] &= ~lose
    out: dict[int, tuple[np.ndarray, SupportPlane | None, np.ndarray]] = {}
    for i, own in owned.items():
        tr, hyp = tracks[i], predicted[tracks[i].id]
        pts = points[i]
        plane = None
        carried = carried_plane(tr, predicted, neighbours)
        if carried is not None:
            window_pts = pts[around[i]]
            near = window_pts[np.abs(window_pts @ carried.normal + carried.offset)
                              < 2 * _TABLE_REACH_M]
            plane = refit_plane(near, carried, plane_inlier_distance(float(hyp.translation[2])),
                                capture_m=_TABLE_REACH_M, seed=seed)
        x0, y0, x1, y1 = wins[i]
        mask = np.zeros((frame.height, frame.width), dtype=bool)
        if plane is None and int(own.sum()) >= min_points:  # no carried table: search
            mask[y0:y1, x0:x1] = own
            plane = estimate_support_plane(frame, mask, pts[own], seed=seed)
        if plane is not None:
            own = own & (plane.height(pts) >= min_height_m)
        if int(own.sum()) < min_points:
            continue
        mask[y0:y1, x0:x1] = own
        out[tr.id] = (mask, plane, np.median(pts[own], axis=0))
    return out


#: Carried planes are one table when their normals are within this (degrees) ...
_SAME_TABLE_DEG = 5.0
#: ... and their heights at each object's centre within this (m).
_SAME_TABLE_M = 0.01


def refit_shared_tables(frame: RGBDFrame, masks: list[np.ndarray], points: list[np.ndarray],
                        carried: list[SupportPlane | None], seed: int = 0
                        ) -> list[SupportPlane | None]:
    """One refit per table that several tracked objects stand on, instead of one per object.

    Objects whose carried planes agree (normals within 5°, heights at their centres within
    1 cm) are one group; a group of two or more has its table refitted once
    (:func:`~priorpose.refine.support_plane.refit_support_plane` on the union of their masks
    and points, from the first one's carried plane). Returns, per object, the refitted table
    of its group, or None where it is alone, has no carried plane or the refit failed (it is
    then refitted on its own).

    Args:
        frame: the frame.
        masks: per object, its ``(H, W)`` bool mask.
        points: per object, ``(N, 3)`` its observed points (camera, m).
        carried: per object, its carried plane (camera frame of ``frame``) or None.
        seed: the refit's random seed.
    """
    out: list[SupportPlane | None] = [None] * len(masks)
    cos = float(np.cos(np.radians(_SAME_TABLE_DEG)))
    left = [i for i, p in enumerate(carried) if p is not None and len(points[i])]
    while left:
        i = left.pop(0)
        ref = carried[i]
        assert ref is not None
        group = [i]
        for j in list(left):
            pj = carried[j]
            assert pj is not None
            c = np.median(points[j], axis=0)[None]
            if float(pj.normal @ ref.normal) >= cos and abs(
                    float(pj.height(c)[0] - ref.height(c)[0])) <= _SAME_TABLE_M:
                group.append(j)
                left.remove(j)
        if len(group) < 2:
            continue
        union = np.logical_or.reduce([masks[k] for k in group])
        plane = refit_support_plane(frame, union, np.concatenate([points[k] for k in group]),
                                    ref, seed=seed)
        for k in group:
            out[k] = plane
    return out
