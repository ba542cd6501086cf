"""Tracks to detections, one to one (the frames with detections)."""

from __future__ import annotations

import numpy as np

from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose
from priorpose.tracking.state import Track, box_and_centre, pixel_box_iou, projected_box

__all__ = ["associate", "MIN_IOU", "CENTRE_GATE", "MIN_CENTRE_GATE_M"]

#: A pair needs its boxes (the prediction's 3D box projected, the detection's) to overlap by
#: at least this IoU ...
MIN_IOU = 0.1
#: ... and the detection's observed centre within this fraction of the prediction's ``||s||``
#: of where the track's observed centre moved with its prediction ...
CENTRE_GATE = 0.5
#: ... but at least this (m). A detection left over by those gates gets a second chance
#: with a track left over: box IoU >= :data:`MIN_IOU` *or* centres within ``||s||`` (an
#: object partly hidden has its observed centre jump while its box still overlaps; one
#: coming back from behind another has its box change while its centre stays).
MIN_CENTRE_GATE_M = 0.03


def associate(frame: RGBDFrame, live: list[Track], predicted: dict[int, ObjectPose],
              detections: list[Detection]
              ) -> tuple[dict[int, int], list[int], list[np.ndarray | None]]:
    """Pair tracks and detections (Hungarian, :func:`scipy.optimize.linear_sum_assignment`).

    A track and a detection can pair when their categories agree (a detection without one
    agrees with any), their boxes overlap by IoU >= :data:`MIN_IOU` and the median of the
    detection's depth points lies within the gate (:data:`CENTRE_GATE` ``||s||``, at least
    :data:`MIN_CENTRE_GATE_M`) of the track's observed median moved as its prediction moved
    (observed medians, not box centres: the camera sees the front of an object). The cost is
    ``(1 - IoU) + distance / gate``. The detections and tracks left over are then paired
    the same way with the looser gate of :data:`MIN_CENTRE_GATE_M`'s note (either test, the
    distance against ``||s||``), so that a partly hidden object keeps its track.

    Args:
        frame: the frame.
        live: the tracks.
        predicted: ``{track id: predicted pose}`` in this frame.
        detections: this frame's detections.

    Returns:
        ``({track id: detection index}, unpaired detection indices, each detection's observed
        centre (3,) or None)``.
    """
    found = [box_and_centre(frame, d.mask) if d.box is None else
             (d.box, box_and_centre(frame, d.mask)[1]) for d in detections]
    big = 1e6
    pairs = np.full((len(live), len(detections), 2), np.nan)  # (IoU, distance / gate)
    for i, tr in enumerate(live):
        hyp = predicted[tr.id]
        hbox = projected_box(frame, hyp)
        if hbox is None:
            continue
        centre = tr.points_centre + (hyp.translation - tr.pose.translation)
        gate = max(MIN_CENTRE_GATE_M, CENTRE_GATE * hyp.scale)
        for k, det in enumerate(detections):
            box, dcentre = found[k]
            if dcentre is None or (det.category is not None and det.category != tr.category):
                continue
            pairs[i, k] = (pixel_box_iou(hbox, box),
                           float(np.linalg.norm(dcentre - centre)) / gate)
    iou, dist = pairs[..., 0], pairs[..., 1]
    matched: dict[int, int] = {}
    if live and detections:
        from scipy.optimize import linear_sum_assignment  # ~1 s to import: when needed

        strict = np.where((iou >= MIN_IOU) & (dist <= 1.0), (1.0 - iou) + dist, big)
        loose = np.where((iou >= MIN_IOU) | (dist <= 1.0 / CENTRE_GATE),
                         (1.0 - iou) + CENTRE_GATE * dist, big)
        for cost in (strict, loose):
            rows_left = [i for i, tr in enumerate(live) if tr.id not in matched]
            cols_left = [k for k in range(len(detections)) if k not in matched.values()]
            if not rows_left or not cols_left:
                break
            sub = np.nan_to_num(cost[np.ix_(rows_left, cols_left)], nan=big)
            rows, cols = linear_sum_assignment(sub)
            matched.update({live[rows_left[i]].id: int(cols_left[k])
                            for i, k in zip(rows, cols) if sub[i, k] < big})
    taken = set(matched.values())
    return (matched, [k for k in range(len(detections)) if k not in taken],
            [c for _, c in found])
