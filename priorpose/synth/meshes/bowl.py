"""Bowls: a revolved open shell with varying depth, flare, foot and wall thickness (axis y)."""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import revolve_profile
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_bowl"]


def build_bowl(rng: np.random.Generator) -> BuiltShape:
    """A bowl of rim radius 1 (builder units), symmetric about y, standing on y = 0.

    The profile runs along the outer wall from the foot to the rim and back down the inner
    wall, so the shell is a closed solid of the sampled thickness.
    """
    R = 1.0
    depth = rng.uniform(0.55, 0.95)
    foot_r = rng.uniform(0.3, 0.6)
    foot_h = rng.uniform(0.0, 0.08)
    flare = rng.uniform(0.5, 1.6)  # exponent of the wall curve: < 1 rounder, > 1 flatter
    thick = rng.uniform(0.025, 0.07)

    s = np.linspace(0.0, 1.0, 14)
    wall_r = foot_r + (R - foot_r) * np.sin(s * np.pi / 2) ** flare
    wall_y = foot_h + s * (depth - foot_h)
    outer = [(0.0, 0.0), (foot_r, 0.0)] + list(zip(wall_r, wall_y))
    inner_r = np.maximum(wall_r - thick, 0.0)[::-1]
    inner_y = np.maximum(wall_y[::-1], foot_h + thick)
    inner = list(zip(inner_r, inner_y)) + [(0.0, foot_h + thick)]
    mesh = revolve_profile(np.array(outer + inner))
    params = dict(depth=depth, foot_radius=foot_r, foot_height=foot_h, flare=flare,
                  thickness=thick)
    return BuiltShape(mesh, params)
