"""The paper's ablation tables (Tables 6, 7, 8) as train-then-evaluate runs on SynthNOCS.

Every variant is the ``cpu-small`` training config plus overrides, trained with the same data,
steps, seed and schedule, then evaluated with ground-truth masks on the same test split
(official-IoU mAP). A variant's run folder holds its checkpoints and ``result.json``; a rerun
skips finished variants and resumes interrupted ones, so a table can be built across
interrupted runs.

    >>> from priorpose.experiments.ablation import TABLES, VARIANTS
    >>> TABLES["A"]
    ('noprior', 'serial', 'gauss', 'joint_nosc', 'full')
    >>> VARIANTS["joint_nosc"].overrides
    ('loss.use_can=false', 'loss.use_cam=false')

The ``cpu-small`` preset has 48 observation and 32 prior seeds and k = 16 (the paper: 96, 64
and k = 32), so ``full`` is Table C's k = 16 row, and k = 64 exceeds both seed pools: every
token then sees all seeds of its stream (kNN gating off). Tables B and C share rows with A
(``joint_nosc`` is Table 7's "w/o Shape Consistency", ``full`` is in every table), so
``--tables A,B,C`` trains 12 variants, plus one per extra seed of ``full``. Latency (Table C)
is measured separately, one variant at a time, on random inputs of the trained sizes, so that
concurrent training jobs do not distort it.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from priorpose.errors import ConfigError, UnknownNameError

__all__ = ["Variant", "VARIANTS", "TABLES", "AblationSettings", "run_variant", "run_ablation",
           "variant_latency", "format_tables"]


@dataclass(frozen=True)
class Variant:
    """One row of an ablation table.

    Attributes:
        name: key in :data:`VARIANTS` and the run folder's name.
        label: the row label used in the paper.
        train_config: packaged training config it starts from.
        backend: estimator backend that runs the trained weights.
        overrides: ``--set`` overrides on the training config (model/loss sections).
        gaussian_prior: train and evaluate with the Gaussian (full covariance) ablation priors
            made from the shipped mean shapes (:func:`priorpose.priors.gaussian_prior`).
        columns: table-specific columns (``L_rec`` ticks, fusion, k, gamma).
    """

    name: str
    label: str
    train_config: str = "cpu-small"
    backend: str = "priorpose"
    overrides: tuple[str, ...] = ()
    gaussian_prior: bool = False
    columns: dict[str, str] = field(default_factory=dict)


_NO_SHAPE_LOSSES = ("loss.use_rec=false", "loss.use_can=false", "loss.use_cam=false")

VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("noprior", "No-Prior", "cpu-small-noprior", "priorpose-noprior"),
    Variant("serial", "Serial D->A", "cpu-small-serial", "priorpose-serial"),
    Variant("gauss", "Gauss. Prior", gaussian_prior=True),
    Variant("joint_nosc", "Joint w/o SC", overrides=("loss.use_can=false", "loss.use_cam=false"),
            columns={"rec": "y", "can": "-", "cam": "-"}),
    Variant("full", "Full", columns={"rec": "y", "can": "y", "cam": "y", "fusion": "seeded",
                                     "k": "16", "gamma": "0.2"}),
    Variant("norecon", "w/o Recon Loss", overrides=("model.use_deformation=false",
                                                    *_NO_SHAPE_LOSSES),
            columns={"rec": "-", "can": "-", "cam": "-"}),
    Variant("plus_can", "+ Canonical Consistency", overrides=("loss.use_cam=false",),
            columns={"rec": "y", "can": "y", "cam": "-"}),
    Variant("plus_cam", "+ Camera Consistency", overrides=("loss.use_can=false",),
            columns={"rec": "y", "can": "-", "cam": "y"}),
    Variant("dense", "Dense self-attn", overrides=("model.fusion=dense",),
            columns={"fusion": "dense", "k": "-", "gamma": "-"}),
    Variant("gamma0", "Seeded (no score)", overrides=("model.gamma=0.0",),
            columns={"fusion": "seeded", "k": "16", "gamma": "0.0"}),
    Variant("k32", "Seeded (k=32)", overrides=("model.knn_k=32",),
            columns={"fusion": "seeded", "k": "32", "gamma": "0.2"}),
    Variant("k64", "Seeded (k=64, = all seeds)", overrides=("model.knn_k=64",),
            columns={"fusion": "seeded", "k": "64", "gamma": "0.2"}),
)}

#: rows of each table, in the paper's order
TABLES: dict[str, tuple[str, ...]] = {
    "A": ("noprior", "serial", "gauss", "joint_nosc", "full"),
    "B": ("norecon", "joint_nosc", "plus_can", "plus_cam", "full"),
    "C": ("dense", "gamma0", "full", "k32", "k64"),
}

_TABLE_TITLES = {
    "A": "Table A (paper Table 6): joint formulation and prior",
    "B": "Table B (paper Table 7): reconstruction and shape-consistency losses",
    "C": "Table C (paper Table 8): fusion type, neighbourhood k, geometry bias gamma",
}
_TABLE_COLUMNS = {"A": (), "B": ("rec", "can", "cam"), "C": ("fusion", "k", "gamma")}
#: training time relative to ``full`` (measured at cpu-small): orders the work queue
_RELATIVE_COST = {"serial": 2.0, "dense": 1.5, "noprior": 0.8}
_METRICS = ("IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")


@dataclass(frozen=True)
class AblationSettings:
    """What every variant shares.

    Attributes:
        data: SynthNOCS root with ``train``, ``val`` (optional) and ``test`` splits.
        out: folder of the run folders (``OUT/<variant>-s<seed>``).
        steps: training steps of each variant (the cosine schedule's length).
        batch_size: samples per step.
        test_split: split evaluated.
        limit: evaluate only the first N test frames (None: all).
        threads: torch threads per job.
        extra: further ``--set`` overrides applied to every variant.
    """

    data: str = "data/synthnocs"
    out: str = "runs/ablation"
    steps: int = 600
    batch_size: int = 16
    test_split: str = "test"
    limit: int | None = None
    threads: int = 1
    extra: tuple[str, ...] = ()


def _run_name(variant: str, seed: int) -> str:
    return f"{variant}-s{seed}"


def _gaussian_priors(folder: Path) -> Path:
    """Write the Gaussian ablation priors of the shipped mean shapes into ``folder`` (once)."""
    from priorpose.core.prior import load_default_priors
    from priorpose.priors.builder import gaussian_prior

    folder.mkdir(parents=True, exist_ok=True)
    for cat, prior in load_default_priors().items():
        path = folder / f"{cat}.npz"
        if not path.is_file():
            tmp = folder / f".{cat}.tmp.npz"
            gaussian_prior(prior, 1024, seed=0).save(tmp)
            os.replace(tmp, path)
    return folder


def _train_overrides(v: Variant, seed: int, s: AblationSettings, priors: Path | None) -> list[str]:
    root = Path(s.data)
    val = root / "val"
    o = [f"data.train_roots=[{root / 'train'}]",
         f"data.val_roots=[{val}]" if val.is_dir() else "data.val_roots=[]",
         f"train.steps={s.steps}", f"train.batch_size={s.batch_size}", f"train.seed={seed}",
         "train.val_every=0", "train.eval_map=false", "train.progress=false",
         f"train.checkpoint_every={max(1, min(100, s.steps))}", "train.keep_every=0",
         "data.group_by_frame=false", "data.num_workers=0", *v.overrides, *s.extra]
    if priors is not None:
        o.append(f"data.priors_dir={priors}")
    return o


def run_variant(name: str, seed: int, settings: AblationSettings) -> dict[str, Any]:
    """Train (or resume) one variant, evaluate it, write and return its ``result.json``.

    A finished variant (its ``result.json`` exists with the same steps, batch size, extra
    overrides and test limit) is read back, not rerun; with other settings it is retrained in
    the same folder only if its checkpoints allow resuming (else a ``ConfigError`` says so).
    """
    import torch

    from priorpose.eval import evaluate
    from priorpose.eval.runner import run_dataset
    from priorpose.train.checkpoint import find_last_checkpoint
    from priorpose.train.config import load_run_config
    from priorpose.train.run import run_training

    v = _variant(name)
    run_dir = Path(settings.out) / _run_name(name, seed)
    result_path = run_dir / "result.json"
    if result_path.is_file():
        done = json.loads(result_path.read_text())
        same = (done.get("steps"), done.get("batch_size"), done.get("extra", []),
                done.get("limit")) == (settings.steps, settings.batch_size, list(settings.extra),
                                       settings.limit)
        if same:
            return done
    torch.set_num_threads(settings.threads)
    priors = _gaussian_priors(Path(settings.out) / "priors-gaussian") if v.gaussian_prior else None
    config = load_run_config(v.train_config, _train_overrides(v, seed, settings, priors))
    t0 = time.perf_counter()
    run_training(config, run_dir, resume=find_last_checkpoint(run_dir) is not None)
    train_s = time.perf_counter() - t0
    est = {"backend": v.backend, "priors": str(priors) if priors else "default"}
    t0 = time.perf_counter()
    measured = run_dataset(Path(settings.data), est, run_dir, settings.test_split,
                           settings.limit, progress=False)
    records = measured.records
    result = {
        "variant": name, "label": v.label, "seed": seed, "steps": settings.steps,
        "batch_size": settings.batch_size, "train_config": v.train_config,
        "overrides": list(v.overrides), "extra": list(settings.extra), "limit": settings.limit,
        "gaussian_prior": v.gaussian_prior,
        "train_wall_s": round(train_s, 1), "eval_wall_s": round(time.perf_counter() - t0, 1),
        "objects": measured.objects,
    }
    for iou in ("official", "exact"):
        r = evaluate(records, iou=iou)
        result[f"mAP_{iou}"] = {k: (None if x is None else round(x, 2))
                                for k, x in r.headline().items()}
        result[f"per_class_{iou}"] = {c: {k: (None if x is None else round(x, 2))
                                          for k, x in m.items()}
                                      for c, m in r.per_class().items()}
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, result_path)
    return result


def variant_latency(name: str, repeats: int = 5) -> dict[str, float]:
    """Forward ms per object (batch 1) and per object in a batch of 8 of a variant's network.

    Random inputs of the trained sizes; the weights do not change the cost.
    """
    import torch

    from priorpose.models.export import example_inputs
    from priorpose.models.priorpose_net import PriorPoseNet
    from priorpose.timing import mean_seconds
    from priorpose.train.build import resolve_model_config
    from priorpose.train.config import apply_overrides, load_run_config

    v = _variant(name)
    base = load_run_config(v.train_config)
    section = apply_overrides({"model": base.model}, [o for o in v.overrides
                                                      if o.startswith("model.")])["model"]
    cfg = resolve_model_config(section)
    torch.manual_seed(0)
    net = PriorPoseNet(cfg).eval()
    gen = torch.Generator().manual_seed(0)
    b1, b8 = example_inputs(cfg, 1, generator=gen), example_inputs(cfg, 8, generator=gen)
    with torch.inference_mode():
        t1 = mean_seconds(lambda: net(b1), repeats)
        t8 = mean_seconds(lambda: net(b8), repeats)
    return {"ms_per_object_B1": round(1000 * t1, 2), "ms_per_object_B8": round(1000 * t8 / 8, 2)}


def _variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise UnknownNameError("ablation variant", name, sorted(VARIANTS))
    return VARIANTS[name]


def _init_worker(threads: int) -> None:
    """Pool worker set-up: torch threads; on Linux, die with the parent (a killed ablation
    leaves no orphan training jobs; their checkpoints make a rerun resume)."""
    import sys

    import torch

    torch.set_num_threads(threads)
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def run_ablation(
    tables: Sequence[str], settings: AblationSettings, seeds: Sequence[int] = (0,),
    full_seeds: Sequence[int] = (0, 1), jobs: int = 1, log: Any = print,
    variants: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Train and evaluate every variant of ``tables``; returns ``{"runs": [...], "latency"}``.

    ``seeds`` applies to every variant, ``full_seeds`` adds seeds of ``full`` (the noise
    estimate). ``variants`` keeps only those rows of ``tables`` (e.g. ``["noprior",
    "full"]``: the prior's gain alone); None keeps every row. ``jobs`` variants train at
    once, each in its own process with ``settings.threads`` torch threads (2 jobs x 1 thread
    beat 1 x 2 by ~30 % on 2 cores).

    Raises:
        UnknownNameError: an unknown table, or a variant that is in none of ``tables``.
        ConfigError: ``jobs`` < 1.
    """
    for t in tables:
        if t not in TABLES:
            raise UnknownNameError("ablation table", t, sorted(TABLES))
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    names = list(dict.fromkeys(n for t in tables for n in TABLES[t]))
    if variants is not None:
        for n in variants:
            if n not in names:
                raise UnknownNameError(f"variant of tables {','.join(tables)}", n, names)
        names = [n for n in names if n in variants]
    todo = [(n, s) for n in names for s in seeds]
    if "full" in names:
        todo += [("full", s) for s in full_seeds if ("full", s) not in todo]
    # longest first, so that parallel jobs finish together (serial trains two fusion stacks)
    todo.sort(key=lambda ns: -_RELATIVE_COST.get(ns[0], 1.0))
    runs: list[dict[str, Any]] = []
    if jobs == 1:
        for n, s in todo:
            log(f"[ablation] {n} seed {s}: training {settings.steps} steps")
            runs.append(run_variant(n, s, settings))
            log(f"[ablation] {n} seed {s}: {runs[-1]['mAP_official']}")
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                                 initargs=(settings.threads,)) as pool:
            futures = {pool.submit(run_variant, n, s, settings): (n, s) for n, s in todo}
            for f in as_completed(futures):
                n, s = futures[f]
                runs.append(f.result())
                log(f"[ablation] {n} seed {s}: {runs[-1]['mAP_official']}")
    latency = {}
    if "C" in tables:
        for n in TABLES["C"]:
            latency[n] = variant_latency(n)
    summary = {"settings": {**settings.__dict__, "extra": list(settings.extra)},
               "runs": sorted(runs, key=lambda r: (names.index(r["variant"]), r["seed"])),
               "latency": latency}
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "tables.md").write_text(format_tables(summary, tables))
    return summary


def _mean_row(runs: list[dict[str, Any]], name: str) -> tuple[dict[str, float], int] | None:
    rows = [r["mAP_official"] for r in runs if r["variant"] == name]
    if not rows:
        return None
    return {m: sum(r[m] or 0.0 for r in rows) / len(rows) for m in _METRICS}, len(rows)


def format_tables(summary: dict[str, Any], tables: Sequence[str]) -> str:
    """Markdown tables (official-IoU mAP %, mean over seeds) of a :func:`run_ablation` summary."""
    runs, lat = summary["runs"], summary.get("latency", {})
    st = summary["settings"]
    lines = [f"Each variant: {st['steps']} steps, batch {st['batch_size']}, SynthNOCS "
             f"`{st['data']}` {st['test_split']} split, GT masks, official-IoU mAP (%).", ""]
    for name in dict.fromkeys(r["variant"] for r in runs):  # every variant with 2+ seeds
        rows = [r for r in runs if r["variant"] == name]
        if len(rows) > 1:
            maps = [r["mAP_official"] for r in rows]
            spread = ", ".join(f"{m} {min(f[m] or 0.0 for f in maps):.1f}-"
                               f"{max(f[m] or 0.0 for f in maps):.1f}" for m in _METRICS)
            lines += [f"Seed noise, {VARIANTS[name].label} over seeds "
                      f"{sorted(r['seed'] for r in rows)}: {spread}.", ""]
    for t in tables:
        cols = _TABLE_COLUMNS[t]
        extra = ["ms/obj B1", "ms/obj B8"] if t == "C" else []
        head = ["Variant", *cols, *_METRICS, "seeds", *extra]
        lines += [f"### {_TABLE_TITLES[t]}", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        for n in TABLES[t]:
            row = _mean_row(runs, n)
            if row is None:
                continue
            vals, k = row
            v = VARIANTS[n]
            cells = [v.label, *(v.columns.get(c, "") for c in cols),
                     *(f"{vals[m]:.1f}" for m in _METRICS), str(k)]
            if t == "C":
                la = lat.get(n, {})
                cells += [f"{la.get('ms_per_object_B1', float('nan')):.1f}",
                          f"{la.get('ms_per_object_B8', float('nan')):.1f}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
