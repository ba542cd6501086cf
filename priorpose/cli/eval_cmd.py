"""``priorpose eval``: score saved NOCS results, or run an estimator over a NOCS-format dataset.

    priorpose eval --results FILE_OR_DIR [--iou official|exact] [--out REPORT_DIR]
    priorpose eval --data DIR --config CFG [--checkpoint C] [--out DIR] [--subset test]
                   [--limit N] [--warmup N] [--iou official|exact] [--bins NAME:EDGES ...]
                   [--detections results/mrcnn_results/real_test]

The table header and metrics.json ("masks") say which masks the estimator ran on: the
dataset's ground-truth masks, or the saved detections of --detections. Both means are given:
over the whole class table (the official six-class mean for NOCS) and over the classes with
ground truth.

``--bins visibility:0,0.4,0.7,1.01`` / ``--bins distance:0,0.6,0.8,10`` (repeatable, with
--data) also score the objects split by visible fraction or camera distance (m), bins
``[lo, hi)``; see docs/evaluation.md.

With --data and --out the report also holds ``results/`` (the results pickles) and
``view.npz`` (observed and shape points per object, ``--view-points``), which
``priorpose view REPORT_DIR --out view.html`` shows in 3D (docs/viewer.md).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from priorpose.errors import ConfigError

__all__ = ["register", "run", "parse_overrides"]


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``eval`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "eval",
        help="NOCS benchmark mAP (3D IoU, degree/cm) of saved results or of a model",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--results", type=Path, help="a results_*.pkl file or a folder of them")
    src.add_argument("--data", type=Path, help="a NOCS-format dataset root to run a model on")
    p.add_argument("--config", help="estimator config (with --data)")
    p.add_argument("--checkpoint", type=Path, default=None, help="model checkpoint (with --data)")
    p.add_argument("--subset", "--split", dest="split", default="test",
                   help="dataset subset (with --data), e.g. Real/test, CAMERA/val or test "
                        "(default test)")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N frames")
    p.add_argument("--warmup", type=int, default=0, metavar="N",
                   help="with --data: estimate the first N frames once, untimed, first (the "
                        "timing is then the steady state of a running process; results are "
                        "the same)")
    p.add_argument("--iou", choices=["official", "exact"], default="official",
                   help="3D IoU variant (default: official, the published numbers' quirk)")
    p.add_argument("--out", type=Path, default=None, help="report folder (metrics.json, ...)")
    p.add_argument("--mask-perturb", default=None, metavar="erode:N|dilate:N",
                   help="with --data: erode or dilate every GT mask by N pixels (robustness to "
                        "imperfect segmentation)")
    p.add_argument("--detections", type=Path, default=None, metavar="DIR",
                   help="with --data: run on saved segmentation results instead of GT masks "
                        "(SPD's results/mrcnn_results/{val,real_test} folder of results_*.pkl)")
    p.add_argument("--bins", action="append", default=None, metavar="NAME:EDGES",
                   help="with --data: also score per bin of a per-object attribute, NAME one of "
                        "visibility (visible fraction of the in-image silhouette), distance "
                        "(||t||, m); EDGES comma-separated, bins [lo, hi); repeatable, e.g. "
                        "visibility:0,0.4,0.7,1.01 distance:0,0.6,0.8,10")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="with --data: override an estimator config key, value parsed as YAML, "
                        "e.g. --set outlier_factor=2.5, or one parameter of a stage, e.g. "
                        "--set refine.registration=upright (repeatable)")
    p.add_argument("--view-points", type=int, default=256, metavar="N",
                   help="with --data and --out: save N observed and N shape points per object "
                        "to view.npz for `priorpose view` (about 3 KiB per object; 0: none)")
    p.set_defaults(func=run)
    return p


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{key: yaml value}`` for estimator config keys (a dotted
    key, ``refine.workers``, sets one parameter of a section: :func:`load_config`)."""
    from priorpose.core.yaml_values import parse_assignment

    return dict(parse_assignment(item, "--set") for item in items)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``priorpose eval``; prints the table, writes the report if ``--out``."""
    from priorpose.eval import evaluate, format_table, read_results, write_report, write_results
    from priorpose.eval.difficulty import parse_bins
    from priorpose.eval.results_io import results_categories
    from priorpose.eval.runner import masks_line

    timings: dict = {}
    binnings = [parse_bins(spec) for spec in (getattr(args, "bins", None) or [])]
    attributes: dict | None = None
    if args.results is not None:
        if args.overrides:
            raise ConfigError("--set needs --data (it changes the estimator that is run)")
        if args.warmup:
            raise ConfigError("--warmup needs --data (it warms up the estimator that is run)")
        if binnings:
            raise ConfigError("--bins needs --data (the per-object attributes come from the "
                              "dataset's masks, poses and models), not --results")
        records = read_results(args.results)
        categories = results_categories(args.results)
        masks = {"kind": "as in the results files", "source": str(args.results)}
    else:
        if args.config is None:
            raise ConfigError("--data needs --config CFG (and usually --checkpoint C)")
        from priorpose.eval.runner import run_dataset

        if args.view_points < 0:
            raise ConfigError(f"--view-points must be >= 0, got {args.view_points}")
        names = tuple(dict.fromkeys(b.name for b in binnings))
        run_ = run_dataset(args.data, args.config, args.checkpoint, args.split, args.limit,
                           mask_perturb=args.mask_perturb, attribute_names=names,
                           overrides=parse_overrides(args.overrides),
                           detections=args.detections,
                           view_points=args.view_points if args.out is not None else 0,
                           warmup=args.warmup)
        records, attributes, categories = run_.records, run_.attributes, run_.categories
        masks = dict(run_.masks or {})
        timings = {"ms_per_object": run_.ms_per_object, "objects": run_.objects,
                   "warmup_frames": args.warmup}
        if args.out is not None:
            write_results(records, Path(args.out) / "results", categories)
            if run_.views is not None:
                from priorpose.viz.view_data import write_view_data

                write_view_data(Path(args.out) / "view.npz", run_.views)
    if args.limit is not None and args.results is not None:
        records = records[: args.limit]
    result = evaluate(records, iou=args.iou, categories=categories)
    companion = evaluate(records, iou="exact" if args.iou == "official" else "official",
                         categories=categories)
    header = masks_line(masks)
    print(format_table(result, header))
    print()
    print(format_table(companion))
    if timings:
        warm = (f", after {timings['warmup_frames']} untimed warm-up frames"
                if timings.get("warmup_frames") else "")
        print(f"{timings['ms_per_object']:.1f} ms per object (predict wall time, "
              f"{timings['objects']} objects{warm})")
    bins_json = (_print_bins(records, binnings, attributes, args.iou, categories)
                 if binnings else None)
    if args.out is not None:
        paths = write_report(result, args.out, companion, {**timings, "masks": masks}, header)
        names = [p.name for p in paths.values()]
        names += [n for n in ("results", "view.npz") if (Path(args.out) / n).exists()
                  and args.data is not None]
        if bins_json is not None:
            import json

            bins_path = Path(args.out) / "bins.json"
            bins_path.write_text(json.dumps(bins_json, indent=2) + "\n")
            names.append(bins_path.name)
        print(f"report written to {Path(args.out)} ({', '.join(names)})")
    return 0


def _print_bins(records: list, binnings: list, attributes: dict | None, iou: str,
                categories: Sequence[str]) -> list:
    """Print one table per binning; returns their JSON (``bins.json``)."""
    from priorpose.eval.difficulty import bins_dict, count_unbinned, evaluate_bins, format_bins_table

    assert attributes is not None
    out = []
    for binning in binnings:
        values = attributes[binning.name]
        results = evaluate_bins(records, values, binning, attributes["pred_gt_index"], iou=iou,
                                categories=categories)
        n_out = count_unbinned(values, binning)
        print()
        print(format_bins_table(binning, results, n_out))
        out.append(bins_dict(binning, results, n_out))
    return out
