"""Cameras: a box body with a cylindrical lens, optional prism hump, grip, flash, eyepiece.

Orientation, read off the NOCS mean shape (``/work/shared/data``): y up; the body is widest
along z, tallest along y and thin along x; the lens points along **+x** (the mean shape's
narrow protrusion at x > 0.05, about 0.3 wide); the prism/viewfinder hump sits on top (+y).
The longest extent (z, 0.65) is the body width, not the lens axis.
"""

from __future__ import annotations

import numpy as np

from priorpose.synth.meshes._build import box, cylinder_x, merge
from priorpose.synth.meshes._shape import BuiltShape

__all__ = ["build_camera"]


def build_camera(rng: np.random.Generator) -> BuiltShape:
    """A camera of body width 1 along z (builder units), lens pointing to +x."""
    bw = 1.0
    bh = rng.uniform(0.48, 0.66)
    bd = rng.uniform(0.25, 0.4)
    lens_r = rng.uniform(0.18, 0.3)
    lens_len = rng.uniform(0.12, 0.32)
    lens_z = rng.uniform(-0.05, 0.15)
    lens_y = rng.uniform(-0.12, 0.02) * bh
    parts = [box([bd, bh, bw], [0.0, 0.0, 0.0])]
    # lens: a barrel and a slightly wider front ring
    x0 = bd / 2
    parts.append(cylinder_x(lens_r, x0 - 0.05, x0 + lens_len, lens_y, lens_z))
    parts.append(cylinder_x(lens_r * 1.08, x0 + 0.7 * lens_len, x0 + lens_len, lens_y, lens_z))
    has_hump = bool(rng.random() < 0.75)
    if has_hump:
        hw, hh = rng.uniform(0.25, 0.4), rng.uniform(0.08, 0.18)
        parts.append(box([0.8 * bd, hh, hw], [-0.05 * bd, bh / 2 + hh / 2, lens_z]))
    has_grip = bool(rng.random() < 0.6)
    if has_grip:
        gw, gd = rng.uniform(0.15, 0.25), rng.uniform(0.08, 0.18)
        parts.append(box([gd, 0.9 * bh, gw], [bd / 2 + gd / 2 - 0.02, -0.04 * bh, bw / 2 - gw / 2]))
    has_flash = bool(rng.random() < 0.4)
    if has_flash:
        parts.append(box([0.12, 0.06, 0.16], [0.1 * bd, bh / 2 + 0.03, -0.3]))
    has_eyepiece = bool(rng.random() < 0.5)
    if has_eyepiece:
        parts.append(box([0.08, 0.14, 0.2], [-bd / 2 - 0.03, 0.25 * bh, lens_z]))
    params = dict(body_height=bh, body_depth=bd, lens_radius=lens_r, lens_length=lens_len,
                  lens_y=lens_y, lens_z=lens_z, hump=has_hump, grip=has_grip, flash=has_flash,
                  eyepiece=has_eyepiece)
    return BuiltShape(merge(parts), params)
