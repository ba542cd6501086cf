"""``priorpose bench [model|fusion|all|ablation|train|resampling|runtime]``: CPU latency,
training throughput, fusion scaling, PyTorch against onnxruntime, and the paper's ablation
tables end to end.

- ``model``: forward latency per object (B=1) and per batch of 8, and training samples/s
  (forward + loss + backward + AdamW step, batch 8), for the ``cpu-small`` and ``paper``
  presets on random inputs of the preset's sizes.
- ``fusion``: the seeded vs dense fusion transformer (``paper`` widths) at L = 768, 1536,
  3072, 6144 tokens (2/3 observation, 1/3 prior): forward time and peak memory. Peak memory is
  the growth of the resident set during the first forward (a warm-up would leave freed memory
  in the allocator for reuse): the peak RSS is reset (Linux ``/proc/self/clear_refs``), then
  ``VmHWM - VmRSS`` of ``/proc/self/status``; each configuration in a fresh subprocess. CPU
  attention runs through ``scaled_dot_product_attention``, whose CPU kernel works in blocks, so
  dense fusion's cost shows in time more than in memory.
- ``train``: end-to-end training throughput on real data: ``priorpose train`` in a fresh
  process per setting (``--setting NAME:KEY=VALUE,KEY=VALUE``; default ``before`` = reading
  frames with one loader worker as the packaged config did until v3, and ``after`` = the
  sample cache, in-process loading), ``--steps`` timed steps after ``--warmup`` steps, on
  ``--data``'s ``train`` split. Reports samples/s of the timed steps, the process's time
  outside the training loop (imports, dataset index, cache build or opening, the final
  checkpoint) and, when a setting built its sample cache, the build time. Values with commas
  (lists) cannot be given in ``--setting``; use ``--set`` for those (applied to every setting).
- ``runtime``: PyTorch against onnxruntime for a model's network (``--model``, default
  ``priorpose``): the network alone at each ``--batches`` size (real objects of rendered
  frames, ms per call and per object) and the whole ``predict`` per object (the estimator
  less its segmenter, classifier and refiner), ``--threads`` threads for both runtimes
  (:func:`priorpose.deploy.bench_runtimes`; it exports the ONNX graphs it needs first)::

      OMP_NUM_THREADS=2 priorpose bench runtime --threads 2 --batches 1,8 --repeats 20
- ``tracking``: :class:`~priorpose.tracking.PoseTracker` against independent per-frame
  predictions on rendered sequences (a camera circling a table: ``--sequences`` scenes, 10
  by default, scene seeds from ``--seed``, ``--orbits`` camera paths each, ``--frames``
  frames, 20 by default; SynthNOCS ``--split``), on the same frames, interleaved, pooled over
  the sequences: mean rotation and translation error, 5deg2cm / 10deg5cm, frame-to-frame
  jitter, id switches and ms per frame, with ground-truth masks and/or the segmenter
  (``--masks gt,segmenter``); one row per sequence and the worst sequence
  (:mod:`priorpose.eval.tracking`)::

      priorpose bench tracking --split val --seed 300 --sequences 10 --orbits 3

- ``robustness``: SynthNOCS-C, each ``--presets`` estimator (default
  ``priorpose,default,geometric``) on the first ``--frames`` SynthNOCS test frames (default
  30) with ground-truth masks, clean and under depth (sensor models, holes, scale bias,
  quantisation), colour and mask corruptions at three severities: ``priorpose eval``'s
  headline mAP and its drop, ``OUT/robustness.json`` and a heat map ``OUT/robustness.png``
  (:mod:`priorpose.eval.robustness`, which holds the corruption table)::

      priorpose bench robustness --presets priorpose,default,geometric --out reports/robustness

- ``ablation``: train every variant of the paper's Tables 6-8 on SynthNOCS with one budget,
  evaluate each on the test split and write ``RUNS/summary.json`` and ``RUNS/tables.md``
  (:mod:`priorpose.experiments.ablation`; resumable, finished variants are not rerun)::

      priorpose bench ablation --tables A,B,C --steps 600 --jobs 2 --data data/synthnocs
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from priorpose.experiments.bench import TOKENS, TRAIN_SETTINGS

__all__ = ["register"]


def _write_json(path: str | Path, data: Any) -> None:
    """Write a benchmark's results as indented JSON (parent folders made) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2))
    print(f"wrote {out}")


def _table(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    fmt = [{k: (f"{r[k]:.2f}" if isinstance(r.get(k), float) else str(r.get(k, "")))
            for k in keys} for r in rows]
    w = {k: max(len(k), *(len(f[k]) for f in fmt)) for k in keys}
    lines = ["  ".join(k.ljust(w[k]) for k in keys)]
    lines += ["  ".join(f[k].ljust(w[k]) for k in keys) for f in fmt]
    return "\n".join(lines)


def _run_ablation(args: argparse.Namespace) -> int:
    from priorpose.experiments.ablation import AblationSettings, format_tables, run_ablation

    tables = [t.strip().upper() for t in args.tables.split(",") if t.strip()]
    args.steps = 600 if args.steps is None else args.steps
    settings = AblationSettings(data=args.data, out=args.runs, steps=args.steps,
                                batch_size=args.batch_size, limit=args.limit,
                                threads=args.threads_per_job, extra=tuple(args.overrides))
    seeds = [int(x) for x in args.seeds.split(",")]
    full_seeds = [int(x) for x in args.full_seeds.split(",")] if args.full_seeds else []
    variants = ([v.strip() for v in args.variants.split(",") if v.strip()]
                if args.variants else None)
    summary = run_ablation(tables, settings, seeds, full_seeds, jobs=args.jobs,
                           variants=variants)
    print(format_tables(summary, tables))
    print(f"wrote {Path(args.runs) / 'summary.json'} and {Path(args.runs) / 'tables.md'}")
    return 0


def _tracker_overrides(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` tracker settings, values read as YAML (``detect_every=3``)."""
    from priorpose.core.yaml_values import parse_assignment

    return dict(parse_assignment(kv, "--track-set", "KEY=VALUE") for kv in pairs)


def _run_tracking(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from priorpose.core.camera import CameraIntrinsics
    from priorpose.errors import InvalidInputError
    from priorpose.estimator import PoseEstimator
    from priorpose.eval.provenance import provenance
    from priorpose.eval.tracking import (
        MASK_SOURCES,
        compare_tracking,
        render_benchmark_sequences,
        sequence_labels,
        worst_sequence,
    )
    from priorpose.tracking import TrackerConfig

    torch.set_num_threads(args.threads)
    masks = [m.strip() for m in args.masks.split(",") if m.strip()]
    bad = [m for m in masks if m not in MASK_SOURCES]
    if bad or not masks:
        raise InvalidInputError(f"--masks {args.masks!r}: valid sources are {list(MASK_SOURCES)}")
    tracker = TrackerConfig.from_dict(_tracker_overrides(args.track_set))
    from priorpose.synth.sensors import describe_sensor, sensor_from_args

    sensor = sensor_from_args(args.sensor, args.sensor_set)
    n_frames = 20 if args.frames is None else args.frames
    intrinsics = CameraIntrinsics.from_spec(args.intrinsics)
    t0 = time.perf_counter()
    sequences = render_benchmark_sequences(args.sequences, n_frames, seed=args.seed,
                                           intrinsics=intrinsics, step_deg=args.step_deg,
                                           split=args.split, sensor=sensor, orbits=args.orbits)
    labels = sequence_labels(args.seed, args.sequences, args.orbits)
    render_s = time.perf_counter() - t0
    est = PoseEstimator.from_config(args.config)
    result: dict[str, Any] = {
        "config": args.config, "threads": args.threads, "torch": torch.__version__,
        "sequences": args.sequences, "orbits": args.orbits, "frames": n_frames,
        "seed": args.seed, "split": args.split,
        "step_deg": args.step_deg, "intrinsics": dataclasses.asdict(intrinsics),
        "min_pixels": args.min_pixels,
        "sensor": describe_sensor(sensor),
        "tracker": {k: list(v) if isinstance(v, tuple) else v
                    for k, v in dataclasses.asdict(tracker).items()},
        "render_s": render_s, **provenance(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "results": {}}
    records = Path(args.records) if args.records else None
    if records is not None:
        records.parent.mkdir(parents=True, exist_ok=True)
        records.write_text("")
    for source in masks:
        res = compare_tracking(est, sequences, masks=source, tracker_config=tracker,
                               min_pixels=args.min_pixels)
        worst = worst_sequence(res["sequences"])
        per_seq = [{"scene_seed": labels[i][0], "orbit": labels[i][1], **v}
                   for i, v in enumerate(res["sequences"])]
        result["results"][source] = {"summary": res["summary"], "per_sequence": per_seq,
                                     "worst_sequence": worst}
        if records is not None:
            with records.open("a") as f:
                for r in res["records"]:
                    seed, orbit = labels[r.sequence]
                    row = {"masks": source, "scene_seed": seed, "orbit": orbit, **r.row()}
                    f.write(json.dumps(row) + "\n")
        print(_table(_sequence_rows(source, per_seq)))
        rows = [{"masks": source, "method": m, **v} for m, v in res["summary"].items()]
        print(_table(rows))
        ind, trk = res["summary"]["independent"], res["summary"]["tracking"]
        print(f"  {source}: tracking is {ind['ms_per_frame'] / trk['ms_per_frame']:.2f}x "
              f"faster per frame; {int(trk['id_switches'])} id switches")
        if worst is not None:
            w = per_seq[worst]
            print(f"  {source}: worst sequence: scene {w['scene_seed']} orbit {w['orbit']}: "
                  f"5deg2cm {100 * w['independent']['5deg2cm']:.1f} -> "
                  f"{100 * w['tracking']['5deg2cm']:.1f}, rotation "
                  f"{w['independent']['rotation_deg']:.2f} -> "
                  f"{w['tracking']['rotation_deg']:.2f} deg")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def _sequence_rows(source: str, per_seq: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One printed row per sequence: independent and tracking side by side."""
    rows = []
    for v in per_seq:
        ind, trk = v["independent"], v["tracking"]
        rows.append({"masks": source, "scene": v["scene_seed"], "orbit": v["orbit"],
                     "ind_rot_deg": ind["rotation_deg"], "ind_trans_cm": ind["translation_cm"],
                     "ind_5deg2cm": 100 * ind["5deg2cm"], "trk_rot_deg": trk["rotation_deg"],
                     "trk_trans_cm": trk["translation_cm"],
                     "trk_5deg2cm": 100 * trk["5deg2cm"],
                     "id_switches": int(trk["id_switches"])})
    return rows


def _comma(text: str | None) -> list[str] | None:
    """A comma list's items (None for None)."""
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def _run_robustness(args: argparse.Namespace) -> int:
    import shlex

    import torch

    from priorpose.errors import InvalidInputError
    from priorpose.eval.robustness import (
        DEFAULT_FRAMES,
        format_summary,
        run_robustness,
        write_robustness,
    )

    if args.merge:
        from priorpose.eval.robustness import merge_robustness

        runs = [json.loads(Path(f).read_text()) for f in _comma(args.merge) or []]
        result = merge_robustness(runs)
        print(format_summary(result))
        js, png = write_robustness(result, args.out or "outputs/robustness")
        print(f"wrote {js} and {png}")
        return 0
    torch.set_num_threads(args.threads)
    presets = _comma(args.presets or "priorpose,default,geometric") or []
    frames = DEFAULT_FRAMES if args.frames is None else args.frames
    try:
        severities = [int(s) for s in _comma(args.severities) or []]
    except ValueError:
        raise InvalidInputError(f"--severities {args.severities!r}: give a comma list of 1, 2, "
                                "3 (e.g. --severities 1,3)") from None
    out = args.out or "outputs/robustness"
    command = ["priorpose", "bench", "robustness", "--presets", ",".join(presets),
               "--frames", str(frames), "--severities", ",".join(map(str, severities)),
               "--seed", str(args.seed), "--threads", str(args.threads), "--out", str(out)]
    if args.families:
        command += ["--families", args.families]
    if args.corruptions:
        command += ["--corruptions", args.corruptions]
    result = run_robustness(presets, frames, families=_comma(args.families),
                            corruptions=_comma(args.corruptions), severities=severities,
                            seed=args.seed, threads=args.threads, command=shlex.join(command),
                            log=print)
    print(format_summary(result))
    js, png = write_robustness(result, out)
    print(f"wrote {js} and {png}")
    return 0


def _run_runtime(args: argparse.Namespace) -> int:
    import torch

    from priorpose.deploy import bench_runtimes

    batches = [int(b) for b in args.batches.split(",")]
    rows = bench_runtimes(args.model, batches=batches, threads=args.threads,
                          repeats=args.repeats)
    print(_table(rows))
    _write_json(args.out, {"threads": args.threads, "torch": torch.__version__,
                           "model": args.model, "runtime": rows})
    return 0


def _run_resampling(args: argparse.Namespace) -> int:
    import torch

    from priorpose.experiments.resampling import resampling_spread

    torch.set_num_threads(args.threads)
    results = [resampling_spread(args.data, c, split=args.split,
                                 limit=40 if args.limit is None else args.limit,
                                 seeds=range(args.n_seeds), progress=True)
               for c in args.configs.split(",")]
    rows = [{"config": r["config"], "category": cat, **g}
            for r in results for cat, g in [("all", r["all"]), *r["per_category"].items()]]
    print(_table(rows))
    _write_json(args.out, {"threads": args.threads, "resampling": results})
    return 0


def _run(args: argparse.Namespace) -> int:
    import torch

    if args.what == "robustness":
        return _run_robustness(args)
    args.out = args.out or "outputs/bench.json"
    if args.what == "resampling":
        return _run_resampling(args)
    if args.what == "ablation":
        return _run_ablation(args)
    if args.what == "runtime":
        return _run_runtime(args)
    if args.what == "tracking":
        return _run_tracking(args)
    if args.what == "train":
        settings = dict(TRAIN_SETTINGS)
        if args.setting:
            settings = {}
            for spec in args.setting:
                name, _, kvs = spec.partition(":")
                settings[name] = [kv for kv in kvs.split(",") if kv]
        steps = 60 if args.steps is None else args.steps
        from priorpose.experiments.bench import bench_train

        rows = bench_train(args.data, settings, steps, args.warmup, args.threads,
                           extra=args.overrides)
        print(_table(rows))
        _write_json(args.out, {"threads": args.threads, "train": rows})
        return 0

    torch.set_num_threads(args.threads)
    result: dict[str, Any] = {"threads": args.threads, "torch": torch.__version__}
    from priorpose.experiments.bench import bench_fusion, bench_model

    if args.what in ("model", "all"):
        result["model"] = bench_model((args.presets or "cpu-small,paper").split(","),
                                      args.repeats)
        print(_table(result["model"]))
    if args.what in ("fusion", "all"):
        tokens = [int(t) for t in args.tokens.split(",")]
        result["fusion"] = bench_fusion(tokens, args.repeats)
        print(_table(result["fusion"]))
    _write_json(args.out, result)
    return 0


def register(subparsers) -> None:
    from priorpose.sensor_args import add_sensor_arguments

    """Add ``priorpose bench`` to the CLI."""
    p = subparsers.add_parser("bench", help="CPU latency / throughput / fusion benchmarks",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("what", nargs="?",
                   choices=("model", "fusion", "all", "ablation", "train", "resampling",
                            "runtime", "tracking", "robustness"),
                   default="all")
    p.add_argument("--presets", default=None,
                   help="model presets timed (model, all; default cpu-small,paper) or estimator "
                        "presets/configs compared (robustness; default "
                        "priorpose,default,geometric)")
    p.add_argument("--tokens", default=",".join(map(str, TOKENS)))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None,
                   help="the JSON file written (default outputs/bench.json), or the folder "
                        "(robustness: robustness.json and robustness.png, default "
                        "outputs/robustness)")
    t = p.add_argument_group("train")
    t.add_argument("--setting", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="a named setting of training overrides (repeatable; default: "
                        "before/after)")
    t.add_argument("--warmup", type=int, default=20, help="untimed steps first")
    rt = p.add_argument_group("runtime")
    rt.add_argument("--model", default="priorpose",
                    help="preset, config or checkpoint whose network is timed")
    rt.add_argument("--batches", default="1,8", help="network batch sizes (comma list)")
    a = p.add_argument_group("ablation")
    a.add_argument("--tables", default="A,B,C", help="tables to build, from A, B, C")
    a.add_argument("--variants", default=None,
                   help="only these rows of the tables (comma list, e.g. noprior,full: the "
                        "prior's gain alone; default: every row)")
    a.add_argument("--data", default="data/synthnocs",
                   help="SynthNOCS root with train/ (val/) test/ splits")
    a.add_argument("--runs", default="runs/ablation", help="folder of the variants' runs")
    a.add_argument("--steps", type=int, default=None,
                   help="training steps of every variant (ablation, default 600) or timed "
                        "steps (train, default 60)")
    a.add_argument("--batch-size", type=int, default=16)
    a.add_argument("--seeds", default="0", help="seeds of every variant (comma list)")
    a.add_argument("--full-seeds", default="0,1", help="seeds of the full model (noise)")
    a.add_argument("--jobs", type=int, default=1, help="variants trained at once")
    a.add_argument("--threads-per-job", type=int, default=1)
    a.add_argument("--limit", type=int, default=None, help="evaluate the first N test frames")
    a.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="training-config override applied to every variant (repeatable)")
    r = p.add_argument_group("resampling")
    r.add_argument("--configs", default="priorpose,default",
                   help="estimator presets or files whose sensitivity to the point sample is "
                        "measured (comma list; --data, --limit default 40, --split)")
    r.add_argument("--split", default="val",
                   help="dataset split (resampling) or SynthNOCS split of the rendered sequences "
                        "(tracking): choose settings on val, report on test")
    r.add_argument("--n-seeds", type=int, default=10, help="point samples per object")
    k = p.add_argument_group("tracking")
    k.add_argument("--sequences", type=int, default=10,
                   help="rendered scenes (scene seeds --seed, --seed + 1, ...), pooled")
    k.add_argument("--orbits", type=int, default=1,
                   help="camera paths per scene, starting 360/N degrees apart")
    k.add_argument("--frames", type=int, default=None,
                   help="frames per sequence (tracking, default 20) or SynthNOCS test frames "
                        "(robustness, default 30)")
    k.add_argument("--seed", type=int, default=0,
                   help="scene seed of the first sequence (tracking) or the corruptions' "
                        "generator seed (robustness)")
    k.add_argument("--step-deg", type=float, default=1.5,
                   help="the camera's turn about the table per frame (degrees)")
    k.add_argument("--intrinsics", default="camera25",
                   help="the rendered camera: 'camera25', 'real275' or a JSON file")
    k.add_argument("--masks", default="gt,segmenter",
                   help="mask sources, from 'gt' (ground-truth masks and categories for both "
                        "methods) and 'segmenter' (the estimator's)")
    k.add_argument("--min-pixels", type=int, default=400,
                   help="objects with fewer visible pixels in a frame are not scored there "
                        "(nor given as ground-truth masks)")
    k.add_argument("--config", default="default", help="estimator config or preset")
    k.add_argument("--track-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a TrackerConfig field (repeatable), e.g. detect_every=3")
    add_sensor_arguments(k, "the depth of the rendered sequences (default: the SynthNOCS noise)")
    k.add_argument("--records", default=None, metavar="FILE.jsonl",
                   help="also write every object-frame of both methods (JSON lines: masks, "
                        "scene seed, frame, object, category, errors, track id and mode)")
    rb = p.add_argument_group(
        "robustness", "SynthNOCS-C (priorpose.eval.robustness holds the corruption table). "
        "Measured cost (2-core Xeon beside a training job, 1 thread): predict per frame per "
        "condition 0.14 s (priorpose), 0.31 s (default), 0.94 s (geometric); the sensor "
        "corruptions render 1.2 s (active-stereo) and 2.4 s (tof) per frame and severity; "
        "the whole table (40 conditions) about 65 s per frame for the three presets, 30 frames "
        "about 35 minutes")
    rb.add_argument("--families", default=None,
                    help="corruption families (comma list from depth, colour, masks; default "
                         "all)")
    rb.add_argument("--corruptions", default=None, metavar="NAME,...",
                    help="only these corruptions (comma list: active-stereo, tof, holes, "
                         "scale, quantisation, exposure, gamma, white-balance, blur, jpeg, "
                         "dilate, erode, jitter)")
    rb.add_argument("--severities", default="1,2,3", help="severities (comma list of 1, 2, 3)")
    rb.add_argument("--merge", default=None, metavar="A.json,B.json",
                    help="combine runs of other presets on the same frames into one table "
                         "and heat map in --out (nothing is run)")
    p.set_defaults(func=_run)
