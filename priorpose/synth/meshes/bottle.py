"""Bottles: a revolved profile with a varying body, shoulder, neck and lip (axis y)."""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import revolve_profile
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_bottle"]


def build_bottle(rng: np.random.Generator) -> BuiltShape:
    """A bottle of body radius 1 (builder units), symmetric about y, standing on y = 0."""
    R = 1.0
    body_h = rng.uniform(2.4, 3.8)
    shoulder_h = rng.uniform(0.6, 1.8)
    neck_r = rng.uniform(0.28, 0.5) * R
    neck_h = rng.uniform(0.5, 1.5)
    waist = rng.uniform(0.0, 0.12)  # an optional pinch in the middle of the body
    shoulder_pow = rng.uniform(0.6, 2.0)  # round (small) to conical (large) shoulder
    base_bevel = rng.uniform(0.03, 0.12)
    lip = rng.uniform(1.05, 1.25)

    prof = [(0.0, 0.0), (R - base_bevel, 0.0), (R, base_bevel)]
    for s in np.linspace(0.1, 1.0, 8):
        y = base_bevel + s * (body_h - base_bevel)
        prof.append((R * (1 - waist * np.sin(np.pi * s) ** 2), y))
    for s in np.linspace(0.1, 1.0, 10):
        r = neck_r + (R - neck_r) * (1 - s**shoulder_pow) ** 0.5
        prof.append((r, body_h + s * shoulder_h))
    top = body_h + shoulder_h + neck_h
    prof += [(neck_r, top - 0.12), (neck_r * lip, top - 0.1), (neck_r * lip, top), (0.0, top)]
    mesh = revolve_profile(np.array(prof))
    params = dict(body_height=body_h, shoulder_height=shoulder_h, neck_radius=neck_r,
                  neck_height=neck_h, waist=waist, shoulder_pow=shoulder_pow)
    return BuiltShape(mesh, params)
