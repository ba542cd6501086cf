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
- ``tracking``: :class:`~priorpose.estimator.PoseTracker` against independent per-frame
  predictions on rendered sequences (a camera circling a table, ``--sequences`` x
  ``--frames``, SynthNOCS test split, scene seeds from ``--seed``), on the same frames,
  interleaved: mean rotation and translation error, 5deg2cm / 10deg5cm, frame-to-frame jitter
  and ms per frame, with ground-truth masks and/or the segmenter (``--masks gt,segmenter``)
  (:mod:`priorpose.eval.tracking`)::

      priorpose bench tracking --sequences 3 --frames 30 --masks gt,segmenter

- ``ablation``: train every variant of the paper's Tables 6-8 on SynthNOCS with one budget,
  evaluate each on the test split and write ``RUNS/summary.json`` and ``RUNS/tables.md``
  (:mod:`priorpose.experiments.ablation`; resumable, finished variants are not rerun)::

      priorpose bench ablation --tables A,B,C --steps 600 --jobs 2 --data data/synthnocs
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["register", "bench_model", "bench_fusion"]

TOKENS = (768, 1536, 3072, 6144)


def _batch(cfg: Any, B: int, gen: Any) -> dict[str, Any]:
    from priorpose.models.export import example_inputs

    return example_inputs(cfg, B, generator=gen)


def _targets(batch: dict[str, Any], B: int, gen: Any) -> dict[str, Any]:
    import numpy as np
    import torch

    from priorpose.geometry.rotations import random_rotation

    rng = np.random.default_rng(0)
    R = torch.stack([torch.as_tensor(random_rotation(rng), dtype=torch.float32)
                     for _ in range(B)])
    N, M = batch["points"].shape[1], batch["prior"].shape[1]
    size = torch.rand(B, 3, generator=gen) * 0.2 + 0.05
    return {"rotation": R, "translation": batch["points"].mean(1), "size": size,
            "scale": size.norm(dim=1), "nocs": torch.rand(B, N, 3, generator=gen) - 0.5,
            "model": torch.rand(B, 1024, 3, generator=gen) - 0.5,
            "handle_visible": torch.ones(B, dtype=torch.bool),
            "sym": torch.zeros(B, dtype=torch.long), "_M": M}


def _time(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def bench_model(presets: list[str], repeats: int = 3, train_steps: int = 3) -> list[dict]:
    """Latency (ms) per object and per batch of 8, and training samples/s, per preset."""
    import torch

    from priorpose.losses import LossConfig, PriorPoseLoss
    from priorpose.models.priorpose_net import PriorPoseNet, get_preset

    rows = []
    for name in presets:
        cfg = get_preset(name)
        torch.manual_seed(0)
        gen = torch.Generator().manual_seed(0)
        net = PriorPoseNet(cfg).eval()
        b1, b8 = _batch(cfg, 1, gen), _batch(cfg, 8, gen)
        with torch.inference_mode():
            t1 = _time(lambda b=b1, net=net: net(b), repeats)
            t8 = _time(lambda b=b8, net=net: net(b), repeats)
        loss = PriorPoseLoss(LossConfig())
        tb = {**b8, **_targets(b8, 8, gen)}
        tb.pop("_M")
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        net.train()

        def step(net=net, tb=tb, opt=opt, loss=loss):
            out = loss(net(tb), tb)["total"]
            opt.zero_grad()
            out.backward()
            opt.step()

        ts = _time(step, train_steps)
        rows.append({"preset": name, "params_M": sum(p.numel() for p in net.parameters()) / 1e6,
                     "forward_ms_per_object_B1": 1000 * t1, "forward_ms_batch8": 1000 * t8,
                     "forward_ms_per_object_B8": 1000 * t8 / 8, "train_samples_per_s": 8 / ts})
    return rows


#: ``priorpose bench train``'s default settings (``--set`` overrides of ``cpu-small``).
TRAIN_SETTINGS = {
    "before": ["data.sample_cache=off", "data.num_workers=1", "data.group_by_frame=true"],
    "after": ["data.sample_cache=auto", "data.num_workers=0", "data.group_by_frame=false"],
}


def bench_train(data: str, settings: dict[str, list[str]], steps: int = 60, warmup: int = 20,
                threads: int = 2, config: str = "cpu-small", workdir: str | None = None,
                extra: list[str] | None = None) -> list[dict]:
    """Training samples/s per setting, each a fresh ``priorpose train`` process.

    Args:
        data: a SynthNOCS-style root with ``train/`` (and ``val/``, unused here).
        settings: name -> ``--set`` overrides.
        steps: timed steps; ``warmup`` steps before them are not timed.
        threads: torch threads of the training process (``OMP_NUM_THREADS``).
        config: the packaged training config.
        workdir: where the throw-away run folders go (a temporary folder by default).
        extra: overrides applied to every setting.
    """
    import csv
    import os
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for name, overrides in settings.items():
            run = Path(tmp) / name
            every = 10 if warmup % 10 == 0 and steps % 10 == 0 else 1
            args = [sys.executable, "-m", "priorpose", "train", "--config", config,
                    "--out", str(run)]
            for kv in [f"data.train_roots=[{Path(data) / 'train'}]", "data.val_roots=[]",
                       f"train.steps={warmup + steps}", f"train.warmup_steps={warmup + steps}",
                       "train.val_every=0", f"train.log_every={every}",
                       f"train.checkpoint_every={10 * (warmup + steps)}", "train.progress=false",
                       *(extra or []), *overrides]:
                args += ["--set", kv]
            env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
            t0 = time.perf_counter()
            proc = subprocess.run(args, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"bench train {name}: priorpose train failed:\n{proc.stderr[-3000:]}")
            with open(run / "log.csv") as f:
                log = [(int(r["step"]), float(r["time_s"])) for r in csv.DictReader(f)]
            t_warm = next(t for st, t in log if st >= warmup)
            t_end = log[-1][1]
            bs = json.loads((run / "config.json").read_text())["train"]["batch_size"]
            built = [json.loads(m.read_text()).get("build_s") for m in
                     _cache_metas_since(t0)]
            rows.append({"setting": name, "samples_per_s": steps * bs / (t_end - t_warm),
                         "outside_loop_s": wall - t_end,
                         "cache_build_s": float(built[0]) if built else 0.0,
                         "overrides": " ".join(overrides)})
    return rows


def _cache_metas_since(t0_perf: float) -> list[Path]:
    """Sample-cache ``meta.json`` files written since ``t0_perf`` (a perf_counter time)."""
    from priorpose.data.sample_cache import default_cache_dir

    since = time.time() - (time.perf_counter() - t0_perf)
    root = default_cache_dir()
    return [m for m in root.glob("samples-*/meta.json") if m.stat().st_mtime >= since] \
        if root.is_dir() else []


def _status_kib(field: str) -> int | None:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in KiB, None if unavailable."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def _reset_peak_rss() -> bool:
    """Reset the process's peak RSS (Linux: write 5 to ``/proc/self/clear_refs``)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _fusion_once(fusion: str, L: int, repeats: int) -> dict:
    import torch

    from priorpose.models.priorpose_net import _Fusion, get_preset

    torch.set_num_threads(2)
    cfg = get_preset("paper").replace(fusion=fusion)
    torch.manual_seed(0)
    f = _Fusion(cfg).eval()
    n_obs, n_prior = 2 * L // 3, L - 2 * L // 3
    D = cfg.d_model
    x = (torch.randn(1, n_obs, D), torch.randn(1, n_obs, 3),
         torch.randn(1, n_prior, D), torch.randn(1, n_prior, 3))
    with torch.inference_mode():
        # the first forward: a warm-up would leave freed memory in the allocator for reuse
        exact = _reset_peak_rss()
        before = _status_kib("VmRSS") if exact else None
        f(*x)
        peak = _status_kib("VmHWM") if exact else None
        t = _time(lambda: f(*x), repeats, warmup=0)
    if before is None or peak is None:  # no /proc: fall back to the lifetime peak
        before, peak = 0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"fusion": fusion, "tokens": L, "forward_ms": 1000 * t,
            "peak_rss_delta_MiB": (peak - before) / 1024}


def bench_fusion(tokens=TOKENS, repeats: int = 2) -> list[dict]:
    """Seeded vs dense fusion, B=1, each (fusion, L) in a fresh subprocess."""
    rows = []
    for L in tokens:
        for fusion in ("seeded", "dense"):
            code = ("import json,sys; from priorpose.cli.bench_cmd import _fusion_once; "
                    f"print(json.dumps(_fusion_once({fusion!r}, {L}, {repeats})))")
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
            if res.returncode:
                rows.append({"fusion": fusion, "tokens": L,
                             "error": res.stderr.strip().splitlines()[-1:]})
            else:
                rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return rows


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


def _tracker_overrides(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` tracker settings, values read as YAML (``detect_every=3``)."""
    import yaml

    from priorpose.errors import ConfigError

    out: dict[str, Any] = {}
    for kv in pairs:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise ConfigError(f"--track-set takes KEY=VALUE, got {kv!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def _run_tracking(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from priorpose.core.camera import CameraIntrinsics
    from priorpose.errors import InvalidInputError
    from priorpose.estimator import PoseEstimator, TrackerConfig
    from priorpose.eval.tracking import MASK_SOURCES, compare_tracking, render_benchmark_sequences

    torch.set_num_threads(args.threads)
    masks = [m.strip() for m in args.masks.split(",") if m.strip()]
    bad = [m for m in masks if m not in MASK_SOURCES]
    if bad or not masks:
        raise InvalidInputError(f"--masks {args.masks!r}: valid sources are {list(MASK_SOURCES)}")
    tracker = TrackerConfig.from_dict(_tracker_overrides(args.track_set))
    n_frames = 30 if args.frames is None else args.frames
    intrinsics = CameraIntrinsics.from_spec(args.intrinsics)
    t0 = time.perf_counter()
    sequences = render_benchmark_sequences(args.sequences, n_frames, seed=args.seed,
                                           intrinsics=intrinsics, step_deg=args.step_deg,
                                           split=args.split)
    render_s = time.perf_counter() - t0
    est = PoseEstimator.from_config(args.config)
    result: dict[str, Any] = {
        "config": args.config, "threads": args.threads, "torch": torch.__version__,
        "sequences": args.sequences, "frames": n_frames, "seed": args.seed,
        "split": args.split,
        "step_deg": args.step_deg, "intrinsics": dataclasses.asdict(intrinsics),
        "min_pixels": args.min_pixels,
        "tracker": {k: list(v) if isinstance(v, tuple) else v
                    for k, v in dataclasses.asdict(tracker).items()},
        "render_s": render_s, "results": {}}
    for source in masks:
        res = compare_tracking(est, sequences, masks=source, tracker_config=tracker,
                               min_pixels=args.min_pixels)
        result["results"][source] = {"summary": res["summary"], "per_sequence": res["sequences"]}
        rows = [{"masks": source, "method": m, **v} for m, v in res["summary"].items()]
        print(_table(rows))
        ind, trk = res["summary"]["independent"], res["summary"]["tracking"]
        print(f"  {source}: tracking is {ind['ms_per_frame'] / trk['ms_per_frame']:.2f}x "
              "faster per frame")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def _run_runtime(args: argparse.Namespace) -> int:
    import torch

    from priorpose.deploy import bench_runtimes

    batches = [int(b) for b in args.batches.split(",")]
    rows = bench_runtimes(args.model, batches=batches, threads=args.threads,
                          repeats=args.repeats)
    print(_table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threads": args.threads, "torch": torch.__version__,
                               "model": args.model, "runtime": rows}, indent=2))
    print(f"wrote {out}")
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
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threads": args.threads, "resampling": results}, indent=2))
    print(f"wrote {out}")
    return 0


def _run(args: argparse.Namespace) -> int:
    import torch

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
        rows = bench_train(args.data, settings, steps, args.warmup, args.threads,
                           extra=args.overrides)
        print(_table(rows))
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"threads": args.threads, "train": rows}, indent=2))
        print(f"wrote {out}")
        return 0

    torch.set_num_threads(args.threads)
    result: dict[str, Any] = {"threads": args.threads, "torch": torch.__version__}
    if args.what in ("model", "all"):
        result["model"] = bench_model(args.presets.split(","), args.repeats)
        print(_table(result["model"]))
    if args.what in ("fusion", "all"):
        tokens = [int(t) for t in args.tokens.split(",")]
        result["fusion"] = bench_fusion(tokens, args.repeats)
        print(_table(result["fusion"]))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    """Add ``priorpose bench`` to the CLI."""
    p = subparsers.add_parser("bench", help="CPU latency / throughput / fusion benchmarks",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("what", nargs="?",
                   choices=("model", "fusion", "all", "ablation", "train", "resampling",
                            "runtime", "tracking"),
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
    r.add_argument("--split", default="val",
                   help="dataset split (resampling) or SynthNOCS split of the rendered sequences "
                        "(tracking): choose settings on val, report on test")
    r.add_argument("--n-seeds", type=int, default=10, help="point samples per object")
    k = p.add_argument_group("tracking")
    k.add_argument("--sequences", type=int, default=3, help="rendered sequences")
    k.add_argument("--frames", type=int, default=None, help="frames per sequence (default 30)")
    k.add_argument("--seed", type=int, default=0, help="scene seed of the first sequence")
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
    p.set_defaults(func=_run)
