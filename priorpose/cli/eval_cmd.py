"""``priorpose eval``: score saved NOCS results, or run an estimator over a NOCS-format dataset.

    priorpose eval --results FILE_OR_DIR [--iou official|exact] [--out REPORT_DIR]
    priorpose eval --data DIR --config CFG [--checkpoint C] [--out DIR] [--split test]
                   [--limit N] [--iou official|exact] [--bins NAME:EDGES ...]

``--bins visibility:0,0.4,0.7,1.01`` / ``--bins distance:0,0.6,0.8,10`` (repeatable, with
--data) also score the objects split by visible fraction or camera distance (m), bins
``[lo, hi)``; see docs/evaluation.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.errors import ConfigError

__all__ = ["register", "run", "records_from_dataset"]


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
    p.add_argument("--split", default="test", help="dataset subset (with --data; default test)")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N frames")
    p.add_argument("--iou", choices=["official", "exact"], default="official",
                   help="3D IoU variant (default: official, the published numbers' quirk)")
    p.add_argument("--out", type=Path, default=None, help="report folder (metrics.json, ...)")
    p.add_argument("--mask-perturb", default=None, metavar="erode:N|dilate:N",
                   help="with --data: erode or dilate every GT mask by N pixels (robustness to "
                        "imperfect segmentation)")
    p.add_argument("--bins", action="append", default=None, metavar="NAME:EDGES",
                   help="with --data: also score per bin of a per-object attribute, NAME one of "
                        "visibility (visible fraction of the in-image silhouette), distance "
                        "(||t||, m); EDGES comma-separated, bins [lo, hi); repeatable, e.g. "
                        "visibility:0,0.4,0.7,1.01 distance:0,0.6,0.8,10")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="with --data: override a top-level estimator config key, value parsed "
                        "as YAML, e.g. --set outlier_factor=2.5 (repeatable)")
    p.set_defaults(func=run)
    return p


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{key: yaml value}`` for top-level estimator config keys."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r} must look like key=value")
        try:
            out[key.strip()] = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {item!r}: value is not valid YAML ({e})") from None
    return out


def _mask_perturbation(spec: str | None):
    """``"erode:N"`` / ``"dilate:N"`` -> a function of a bool mask; None -> identity."""
    if spec is None:
        return lambda m: m
    from scipy import ndimage

    op, _, n = spec.partition(":")
    if op not in ("erode", "dilate") or not n.isdigit() or int(n) < 1:
        raise ConfigError(f"--mask-perturb {spec!r} is not valid. Valid: 'erode:N' or "
                          "'dilate:N' with N >= 1 pixels")
    fn = ndimage.binary_erosion if op == "erode" else ndimage.binary_dilation
    return lambda m: fn(m, iterations=int(n))


def records_from_dataset(
    data: Path, config: str | Path, checkpoint: Path | None, split: str, limit: int | None,
    timings: dict | None = None, progress: bool = True, mask_perturb: str | None = None,
    attributes: dict | None = None, attribute_names: Sequence[str] = ("visibility", "distance"),
    overrides: dict[str, Any] | None = None,
) -> list:
    """Run the estimator on GT detections (from the instance masks) of every frame.

    ``timings``, when given, receives ``ms_per_object`` (wall time of ``predict`` per object)
    and ``objects``. ``mask_perturb`` (``"erode:N"`` / ``"dilate:N"``) erodes or dilates every
    GT mask by N pixels before it reaches the estimator. ``overrides`` replace top-level keys
    of the estimator config (``{"outlier_factor": 2.5}``).

    ``attributes``, when given, receives per record (same order as the returned list): for each
    name in ``attribute_names`` (:data:`priorpose.eval.difficulty.ATTRIBUTES`), a ``(K,)`` array
    of that attribute of the record's GT objects (computed on the unperturbed GT masks); and
    ``"pred_gt_index"``, a ``(P,)`` int array, the GT object each prediction was made from.
    Predictions are one per GT mask, in order, except failures without a NOCS category, which
    :meth:`EvalRecord.from_poses` drops (cannot happen with GT categories); the index says which.
    """
    import time

    from tqdm import tqdm

    from priorpose.core import NOCS_CATEGORIES, Detection
    from priorpose.data.nocs_format import list_frames, read_frame
    from priorpose.estimator import PoseEstimator
    from priorpose.eval.records import EvalRecord

    perturb = _mask_perturbation(mask_perturb)
    if attributes is not None:
        from priorpose.eval.difficulty import ATTRIBUTES, object_attributes

        bad = [n for n in attribute_names if n not in ATTRIBUTES]
        if bad:
            raise ConfigError(f"attributes {bad} are not valid. Valid: {list(ATTRIBUTES)}")
        for name in (*attribute_names, "pred_gt_index"):
            attributes.setdefault(name, [])
    estimator = PoseEstimator.from_config(config, checkpoint=checkpoint, **(overrides or {}))
    refs = list_frames(data, split)
    if not refs:
        subsets = sorted({r.subset for r in list_frames(data)})
        hint = (f"its frames are in subsets {subsets[:8]}: pass one as --split"
                if subsets else "it holds no frames (*_color.png with a _meta.txt)")
        raise ConfigError(f"--data {data} has no frames in split {split!r}; {hint}")
    if limit is not None:
        refs = refs[:limit]
    records = []
    predict_s, n_objects = 0.0, 0
    for i, ref in enumerate(tqdm(refs, desc="eval", unit="frame", disable=not progress)):
        nf = read_frame(ref)
        objs = [o for o in nf.objects
                if not getattr(o, "is_distractor", False) and o.category in NOCS_CATEGORIES]
        objs = [o for o in objs if np.any(nf.instance_mask == o.instance_id)]
        dets = [Detection(perturb(nf.instance_mask == o.instance_id), o.category, 1.0)
                for o in objs]
        t0 = time.perf_counter()
        preds = estimator.predict(nf.frame, dets) if dets else []
        predict_s += time.perf_counter() - t0
        n_objects += len(dets)
        gt_ids = np.array([NOCS_CATEGORIES.index(o.category) + 1 for o in objs], dtype=np.int32)
        gt_sRT = np.tile(np.eye(4), (len(objs), 1, 1))
        for k, o in enumerate(objs):
            gt_sRT[k, :3, :3] = o.scale * np.asarray(o.rotation)
            gt_sRT[k, :3, 3] = o.translation
        gt_ext = np.array([np.asarray(o.size) / o.scale for o in objs]).reshape(-1, 3)
        hv = np.array([int(bool(o.handle_visible)) for o in objs], dtype=np.int32)
        pred_rec = EvalRecord.from_poses(str(getattr(ref, "name", i)), [], preds)
        if attributes is not None:
            for name, values in object_attributes(nf, objs, attribute_names).items():
                attributes[name].append(values)
            # the predictions from_poses keeps, in order (its filter): one per GT mask
            kept = [k for k, p in enumerate(preds) if p.ok or p.category in NOCS_CATEGORIES]
            if len(preds) != len(objs) or len(kept) != len(pred_rec.pred_class_ids):
                raise RuntimeError(f"{pred_rec.image_id}: {len(preds)} predictions for "
                                   f"{len(objs)} GT masks; expected one per mask, in order")
            attributes["pred_gt_index"].append(np.array(kept, dtype=np.int64))
        records.append(EvalRecord(
            pred_rec.image_id, gt_ids, gt_sRT, gt_ext, hv, pred_rec.pred_class_ids,
            pred_rec.pred_sRT, pred_rec.pred_scales, pred_rec.pred_scores,
        ))
    if timings is not None:
        timings["ms_per_object"] = 1000 * predict_s / max(n_objects, 1)
        timings["objects"] = n_objects
    return records


def run(args: argparse.Namespace) -> int:
    """Entry point of ``priorpose eval``; prints the table, writes the report if ``--out``."""
    from priorpose.eval import evaluate, format_table, read_results, write_report, write_results
    from priorpose.eval.difficulty import parse_bins

    timings: dict = {}
    binnings = [parse_bins(spec) for spec in (getattr(args, "bins", None) or [])]
    attributes: dict | None = None
    if args.results is not None:
        if args.overrides:
            raise ConfigError("--set needs --data (it changes the estimator that is run)")
        if binnings:
            raise ConfigError("--bins needs --data (the per-object attributes come from the "
                              "dataset's masks, poses and models), not --results")
        records = read_results(args.results)
    else:
        if args.config is None:
            raise ConfigError("--data needs --config CFG (and usually --checkpoint C)")
        names = tuple(dict.fromkeys(b.name for b in binnings))
        attributes = {} if binnings else None
        records = records_from_dataset(args.data, args.config, args.checkpoint, args.split,
                                       args.limit, timings, mask_perturb=args.mask_perturb,
                                       attributes=attributes, attribute_names=names,
                                       overrides=parse_overrides(args.overrides))
        if args.out is not None:
            write_results(records, Path(args.out) / "results")
    if args.limit is not None and args.results is not None:
        records = records[: args.limit]
    result = evaluate(records, iou=args.iou)
    companion = evaluate(records, iou="exact" if args.iou == "official" else "official")
    print(format_table(result))
    print()
    print(format_table(companion))
    if timings:
        print(f"{timings['ms_per_object']:.1f} ms per object (predict wall time, "
              f"{timings['objects']} objects)")
    bins_json = _print_bins(records, binnings, attributes, args.iou) if binnings else None
    if args.out is not None:
        paths = write_report(result, args.out, companion, timings)
        names = [p.name for p in paths.values()]
        if bins_json is not None:
            import json

            bins_path = Path(args.out) / "bins.json"
            bins_path.write_text(json.dumps(bins_json, indent=2) + "\n")
            names.append(bins_path.name)
        print(f"report written to {Path(args.out)} ({', '.join(names)})")
    return 0


def _print_bins(records: list, binnings: list, attributes: dict | None, iou: str) -> list:
    """Print one table per binning; returns their JSON (``bins.json``)."""
    from priorpose.eval.difficulty import bins_dict, count_unbinned, evaluate_bins, format_bins_table

    assert attributes is not None
    out = []
    for binning in binnings:
        values = attributes[binning.name]
        results = evaluate_bins(records, values, binning, attributes["pred_gt_index"], iou=iou)
        n_out = count_unbinned(values, binning)
        print()
        print(format_bins_table(binning, results, n_out))
        out.append(bins_dict(binning, results, n_out))
    return out
