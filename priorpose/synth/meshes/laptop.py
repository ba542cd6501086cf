"""Laptops: a base slab and a screen slab hinged at the base's -x edge.

Orientation (read off the NOCS mean shape): y up, the base lies flat with its depth along x,
the hinge runs along z at the base's -x edge, and the open screen rises from the hinge
(leaning towards -x when opened past 90 degrees). The keyboard side faces +y, the viewer +x.
"""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import box, merge
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_laptop"]


def build_laptop(rng: np.random.Generator) -> BuiltShape:
    """A laptop of base depth 1 (builder units) opened 70-130 degrees."""
    D = 1.0
    W = rng.uniform(1.2, 1.6) * D
    screen_len = rng.uniform(0.75, 1.0) * D
    tb = rng.uniform(0.03, 0.07) * D
    ts = rng.uniform(0.02, 0.045) * D
    angle = np.radians(rng.uniform(70.0, 130.0))

    base = box([D, tb, W], [D / 2, tb / 2, 0.0])
    keys = box([0.55 * D, 0.01 * D, 0.85 * W], [0.55 * D, tb + 0.004 * D, 0.0])
    d = np.array([np.cos(angle), np.sin(angle), 0.0])  # along the screen, away from the hinge
    back = np.array([-np.sin(angle), np.cos(angle), 0.0])  # the screen's rear side
    Rs = np.stack([d, back, [0.0, 0.0, 1.0]], 1)
    hinge = np.array([0.0, tb, 0.0])
    screen = box([screen_len, ts, W], hinge + d * screen_len / 2 + back * ts / 2, Rs)
    params = dict(width=W, screen_length=screen_len, base_thickness=tb, screen_thickness=ts,
                  opening_deg=float(np.degrees(angle)))
    return BuiltShape(merge([base, keys, screen]), params)
