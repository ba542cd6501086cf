"""``priorpose prepare nocs``: label the official NOCS release for training and evaluation.

    priorpose prepare nocs --root data/NOCS [--out DIR] [--workers N] [--subsets CAMERA/train,...]
                           [--nocs-results results/nocs_results] [--limit N]

Writes the per-frame labels, model point pickles, mug re-centring table, category priors and
a report (``prepare_nocs.json``, also printed); see docs/datasets.md ("From download to the
paper's table") for every rule and where it comes from. Rerunning resumes.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``prepare`` (with its ``nocs`` subcommand) to the ``priorpose`` CLI."""
    p = subparsers.add_parser("prepare", help="prepare a downloaded dataset (NOCS) for training "
                              "and evaluation")
    sub = p.add_subparsers(dest="prepare_command", required=True)
    n = sub.add_parser("nocs", help="labels, model points and priors from the NOCS release",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    n.add_argument("--root", type=Path, required=True,
                   help="the unpacked release: CAMERA/, Real/, obj_models/, gts/")
    n.add_argument("--out", type=Path, default=None,
                   help="output folder (default: --root, labels next to the frames as SPD "
                        "writes them); another folder links to --root's files")
    n.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    n.add_argument("--subsets", default=None, metavar="A,B",
                   help="comma-separated, of CAMERA/train, Real/train, CAMERA/val, Real/test "
                        "(default: all present)")
    n.add_argument("--nocs-results", type=Path, default=None, metavar="DIR",
                   help="SPD's results/nocs_results (NOCS's results, with the mug handle "
                        "visibility of the test frames); default: ROOT/results/nocs_results "
                        "or ROOT/../results/nocs_results when present, else estimated")
    n.add_argument("--prior-points", type=int, default=1024, help="points per category prior")
    n.add_argument("--prior-iterations", type=int, default=300,
                   help="Adam steps of each category's mean shape")
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--no-composed-depth", dest="composed_depth", action="store_false",
                   help="with --out: do not link camera_full_depths, so that CAMERA frames are "
                        "read with their _depth.png (objects only) as SPD trains and evaluates")
    n.add_argument("--limit", type=int, default=None, help="only the first N frames per subset")
    n.add_argument("--quiet", action="store_true", help="no progress bars")
    n.set_defaults(func=_run_nocs)


def _run_nocs(args: argparse.Namespace) -> int:
    from priorpose.data.nocs_prepare import prepare_nocs
    from priorpose.errors import ConfigError

    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    subsets = [s.strip() for s in args.subsets.split(",") if s.strip()] if args.subsets else None
    report = prepare_nocs(args.root, args.out, workers=args.workers, subsets=subsets,
                          nocs_results=args.nocs_results, prior_points=args.prior_points,
                          prior_iterations=args.prior_iterations, seed=args.seed,
                          limit=args.limit, progress=not args.quiet,
                          composed_depth=args.composed_depth)
    print(report.summary())
    out = args.out if args.out is not None else args.root
    print(f"report written to {Path(out) / 'prepare_nocs.json'} ({report.seconds:.1f} s)")
    return 0
