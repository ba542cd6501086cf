"""Mugs: a revolved cup body with a round or squared handle on the +x side."""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import merge, revolve_profile, sweep_tube
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_mug"]


def build_mug(rng: np.random.Generator) -> BuiltShape:
    """A mug of top radius 1 (builder units), standing on y = 0, handle towards +x.

    ``x_marks["handle_x_min"]`` is the largest body radius: canonical points with a larger x
    belong to the handle.
    """
    R = 1.0
    H = rng.uniform(1.7, 2.6)
    taper = rng.uniform(0.8, 1.0)  # bottom radius / top radius
    thick = rng.uniform(0.05, 0.1)
    handle_reach = rng.uniform(0.6, 0.95)  # how far the handle sticks out beyond the rim
    handle_span = rng.uniform(0.5, 0.8) * H  # vertical distance between the attachments
    tube_r = rng.uniform(0.07, 0.14)
    squared = bool(rng.random() < 0.4)

    rb = R * taper
    prof = [(0.0, 0.0), (rb, 0.0), (R, H), (R - thick, H), (rb - thick, thick), (0.0, thick)]
    body = revolve_profile(np.array(prof))

    y_mid = H * rng.uniform(0.45, 0.55)
    y0, y1 = y_mid - handle_span / 2, y_mid + handle_span / 2

    def wall_x(y: float) -> float:  # inside the wall, so the handle meets the body
        return rb + (R - rb) * y / H - thick / 2

    x_out = R + handle_reach - tube_r
    if squared:
        corner = min(0.25, (x_out - R) * 0.8)
        a = np.linspace(0, np.pi / 2, 5)
        path = [(wall_x(y0), y0)]
        path += [(x_out - corner + corner * np.sin(t), y0 + corner - corner * np.cos(t)) for t in a]
        path += [(x_out - corner + corner * np.cos(t), y1 - corner + corner * np.sin(t)) for t in a]
        path += [(wall_x(y1), y1)]
        path = np.array(path)
    else:
        cx = wall_x(y_mid)
        ax, ay = x_out - cx, handle_span / 2
        t = np.linspace(-np.pi / 2, np.pi / 2, 24)
        path = np.stack([cx + ax * np.cos(t), y_mid + ay * np.sin(t)], 1)
    handle = sweep_tube(path, tube_r)
    params = dict(height=H, taper=taper, thickness=thick, handle_reach=handle_reach,
                  handle_span=handle_span, tube_radius=tube_r, squared_handle=squared)
    return BuiltShape(merge([body, handle]), params, x_marks={"handle_x_min": R})
