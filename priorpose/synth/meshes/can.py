"""Cans: cylinders with varying aspect, rolled rims and a recessed lid (axis y)."""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import revolve_profile
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_can"]


def build_can(rng: np.random.Generator) -> BuiltShape:
    """A can of radius 1 (builder units), symmetric about y, standing on y = 0."""
    R = 1.0
    H = rng.uniform(2.4, 4.2)
    rim_in = rng.uniform(0.04, 0.15)  # how far the top/bottom taper in
    rim_h = rng.uniform(0.06, 0.3)
    lid_depth = rng.uniform(0.02, 0.1)
    bulge = rng.uniform(0.0, 0.03)

    prof = [(0.0, 0.02), (R - rim_in, 0.0), (R, rim_h)]
    for s in np.linspace(0.2, 0.8, 4):
        prof.append((R * (1 + bulge * np.sin(np.pi * s)), rim_h + s * (H - 2 * rim_h)))
    prof += [(R, H - rim_h), (R - rim_in, H - 0.02), (R - rim_in, H),
             (R - rim_in - 0.04, H), (R - rim_in - 0.04, H - lid_depth), (0.0, H - lid_depth)]
    mesh = revolve_profile(np.array(prof))
    params = dict(height=H, rim_inset=rim_in, rim_height=rim_h, lid_depth=lid_depth,
                  bulge=bulge)
    return BuiltShape(mesh, params)
