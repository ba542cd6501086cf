"""Accuracy and time of the geometric backend on rendered tabletop views (README table).

Run from the repository root::

    OMP_NUM_THREADS=1 python plugins/priorpose-geometric/benchmarks/synthetic_views.py

(``--no-table`` renders without the table; categories as a comma list, e.g. ``mug,can``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from priorpose.core.prior import default_symmetry
from priorpose.geometry import geodesic_angle_deg, y_axis_angle_deg
from priorpose.synth.meshes import generate_instance

from priorpose_geometric import GeometricBackend

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _render import render_view  # noqa: E402  (the test renderer)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("categories", nargs="?", default="mug,can,bowl,bottle,laptop,camera")
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    for cat in args.categories.split(","):
        prior = np.asarray(generate_instance(cat, 100).mesh.sample(1024, seed=0))
        for seed, yaw in [(1, -0.6), (2, 1.5), (3, 2.8)]:
            v = render_view(generate_instance(cat, seed).mesh, cat, prior, yaw=yaw,
                            table=not args.no_table, seed=seed)
            t0 = time.perf_counter()
            [p] = GeometricBackend().estimate(v.batch)
            ms = (time.perf_counter() - t0) * 1e3
            if not p.ok:
                print(cat, seed, p.status.value, p.message)
                continue
            sym = default_symmetry(cat).kind == "continuous_y"
            err = (y_axis_angle_deg if sym else geodesic_angle_deg)(p.rotation, v.gt.rotation)
            dt = 1e3 * np.linalg.norm(p.translation - v.gt.translation)
            print(f"{cat:7s} seed {seed} yaw {yaw:+.1f}: rot {err:5.1f} deg  t {dt:5.1f} mm  "
                  f"size/gt {np.round(p.size / v.gt.size, 2)}  plane {p.extras['support_plane']}"
                  f"  {ms:.0f} ms")


if __name__ == "__main__":
    main()
