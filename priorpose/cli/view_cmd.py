"""``priorpose view``: one self-contained HTML page to look at results in 3D.

    priorpose view REPORT_DIR --out view.html      # priorpose eval --data ... --out REPORT_DIR
    priorpose view outputs/predict --out view.html # priorpose predict --out outputs/predict
    priorpose view results_dir --out view.html     # results_*.pkl: boxes only

The page works offline (plotly's JavaScript is embedded); see docs/viewer.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from priorpose.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="an interactive 3D HTML page of an eval report or a "
                                    "predict output", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", type=Path,
                   help="an eval report folder, a predict output folder or results pickles")
    p.add_argument("--out", type=Path, default=Path("view.html"), help="the HTML file to write")
    p.add_argument("--points", type=int, default=256,
                   help="at most N observed and N shape points per object (default 256)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from priorpose.viz.viewer import write_view

    if args.points < 0:
        raise ConfigError(f"--points must be >= 0, got {args.points}")
    out, page = write_view(args.results, args.out, points=args.points)
    size = out.stat().st_size / 2**20
    print(f"wrote {out} ({page.n_rows} objects in {page.n_frames} image(s), {size:.1f} MiB); "
          "open it in a browser")
    return 0
