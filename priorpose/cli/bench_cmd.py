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
- ``ablation``: train every variant of the paper's Tables 6-8 on SynthNOCS with one budget,
  evaluate each on the test split and write ``RUNS/summary.json`` and ``RUNS/tables.md``
  (:mod:`priorpose.experiments.ablation`; resumable, finished variants are not rerun)::

      priorpose bench ablation --tables A,B,C --steps 600 --jobs 2 --data data/synthnocs
"""

from __future__ import annotations

import argparse
import json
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
    summary = run_ablation(tables, settings, seeds, full_seeds, jobs=args.jobs)
    print(format_tables(summary, tables))
    print(f"wrote {Path(args.runs) / 'summary.json'} and {Path(args.runs) / 'tables.md'}")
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

    if args.what == "resampling":
        return _run_resampling(args)
    if args.what == "ablation":
        return _run_ablation(args)
    if args.what == "runtime":
        return _run_runtime(args)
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
        result["model"] = bench_model(args.presets.split(","), args.repeats)
        print(_table(result["model"]))
    if args.what in ("fusion", "all"):
        tokens = [int(t) for t in args.tokens.split(",")]
        result["fusion"] = bench_fusion(tokens, args.repeats)
        print(_table(result["fusion"]))
    _write_json(args.out, result)
    return 0


def register(subparsers) -> None:
    """Add ``priorpose bench`` to the CLI."""
    p = subparsers.add_parser("bench", help="CPU latency / throughput / fusion benchmarks",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("what", nargs="?",
                   choices=("model", "fusion", "all", "ablation", "train", "resampling",
                            "runtime"),
                   default="all")
    p.add_argument("--presets", default="cpu-small,paper")
    p.add_argument("--tokens", default=",".join(map(str, TOKENS)))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="outputs/bench.json")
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
    r.add_argument("--split", default="val")
    r.add_argument("--n-seeds", type=int, default=10, help="point samples per object")
    p.set_defaults(func=_run)
