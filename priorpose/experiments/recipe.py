"""One command from an empty machine to a trained, evaluated model: ``priorpose recipe``.

Meant for a rented GPU box (e.g. one CUDA GPU and 16 cores for a few minutes), where nothing
is prepared: it renders SynthNOCS there, trains a config for a wall-clock budget, evaluates on
the val split and leaves everything in one folder::

    OUT/data/{train,val}/        the rendered frames (SynthNOCS train prefix, val prefix)
    OUT/run/                     the training run (checkpoints, log.csv, config.json)
    OUT/model.safetensors        the exported weights (+ .sha256), loadable with --checkpoint
    OUT/report/                  priorpose eval on val (metrics.json, table, results)
    OUT/recipe.json              what was done: settings, timings, samples/s, val metrics

The training budget is met by sizing the schedule, not by cutting it: a probe of
``probe_steps`` steps (in ``OUT/probe``, deleted afterwards) measures the step time on this
machine, then the run gets ``steps = rate x remaining budget`` (its cosine ends in time) and
``train.max_minutes`` as a safety stop. Rendering and evaluation are outside the budget.
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from priorpose.errors import ConfigError

__all__ = ["RecipeSettings", "run_recipe"]


@dataclass(frozen=True)
class RecipeSettings:
    """What :func:`run_recipe` does.

    Attributes:
        out: the output folder.
        minutes: training wall-clock budget (probe included).
        config: packaged training config (``paper``, ``cpu-small``, ...) or a YAML path.
        device: ``"cuda"`` or ``"cpu"``.
        train_frames: SynthNOCS train frames to render (the first ones of the train split).
        val_frames: SynthNOCS val frames to render and evaluate on (the first ones of val).
        workers: processes for rendering and for the sample cache.
        probe_steps: steps of the throughput probe (at least 4).
        overrides: ``--set`` overrides of the training config.
    """

    out: str
    minutes: float = 8.0
    config: str = "paper"
    device: str = "cuda"
    train_frames: int = 3000
    val_frames: int = 300
    workers: int = 16
    probe_steps: int = 30
    overrides: tuple[str, ...] = field(default_factory=tuple)


def _render(root: Path, split: str, frames: int, workers: int) -> dict[str, Any]:
    from priorpose.data.generate import generate
    from priorpose.data.synthnocs import SYNTHNOCS

    return generate(root, replace(SYNTHNOCS[split], frames=frames), workers, False, "SynthNOCS")


def _steps_per_s(log: Path, skip: int) -> float:
    """Steps/s over the logged steps after ``skip``, from a run's ``log.csv``."""
    with open(log) as f:
        rows = [(int(r["step"]), float(r["time_s"])) for r in csv.DictReader(f)]
    rows = [r for r in rows if r[0] > skip] or rows
    if len(rows) < 2:
        raise ConfigError(f"{log}: too few logged steps to measure the step time")
    (s0, t0), (s1, t1) = rows[0], rows[-1]
    return (s1 - s0) / max(t1 - t0, 1e-9)


def run_recipe(s: RecipeSettings, progress: bool = True) -> dict[str, Any]:
    """Render, probe, train for the budget, export, evaluate on val; returns ``recipe.json``."""
    from priorpose.eval import evaluate, write_report, write_results
    from priorpose.eval.runner import run_dataset
    from priorpose.train.checkpoint import export_inference
    from priorpose.train.config import load_run_config
    from priorpose.train.run import run_training

    if s.minutes <= 0:
        raise ConfigError(f"--minutes must be > 0, got {s.minutes}")
    if s.probe_steps < 4:
        raise ConfigError(f"--probe-steps must be >= 4, got {s.probe_steps}")
    out = Path(s.out)
    data = out / "data"
    info: dict[str, Any] = {"settings": asdict(s)}
    t = time.perf_counter()
    _render(data, "train", s.train_frames, s.workers)
    _render(data, "val", s.val_frames, s.workers)
    info["render_s"] = round(time.perf_counter() - t, 1)

    base = [f"data.train_roots=[{data / 'train'}]", f"data.val_roots=[{data / 'val'}]",
            "train.val_every=0", "train.progress=" + ("true" if progress else "false"),
            f"data.sample_cache={out / 'cache'}", *s.overrides]
    cfg0 = load_run_config(s.config, base)
    bs = cfg0.train.batch_size
    budget_t0 = time.perf_counter()
    # probe: the same config, a few steps, for the step time of this machine
    probe = out / "probe"
    shutil.rmtree(probe, ignore_errors=True)
    pcfg = load_run_config(s.config, [*base, f"train.steps={s.probe_steps}",
                                      f"train.warmup_steps={s.probe_steps}", "train.log_every=1",
                                      f"train.checkpoint_every={10 * s.probe_steps}"])
    run_training(pcfg, probe, device=s.device)
    steps_per_s = _steps_per_s(probe / "log.csv", skip=max(2, s.probe_steps // 3))
    shutil.rmtree(probe, ignore_errors=True)
    left_s = 60.0 * s.minutes - (time.perf_counter() - budget_t0)
    # keep 5 % for start-up and the last checkpoint
    steps = max(1, int(0.95 * left_s * steps_per_s))
    warmup = min(cfg0.train.warmup_steps, max(1, steps // 10))
    info.update(probe_steps_per_s=round(steps_per_s, 3), steps=steps, warmup_steps=warmup)
    cfg = load_run_config(s.config, [*base, f"train.steps={steps}",
                                     f"train.warmup_steps={warmup}",
                                     f"train.max_minutes={max(left_s, 1.0) / 60.0}",
                                     f"train.checkpoint_every={max(1, min(1000, steps // 4))}"])
    run_dir = out / "run"
    res = run_training(cfg, run_dir, resume=True, device=s.device)
    info.update(trained_steps=res.step, samples=res.step * bs,
                train_samples_per_s=round(res.samples_per_s, 2),
                train_s=round(time.perf_counter() - budget_t0, 1))
    if res.last_checkpoint is None:
        raise ConfigError(f"training in {run_dir} wrote no checkpoint")
    model = out / "model.safetensors"
    export_inference(res.last_checkpoint, model)

    t = time.perf_counter()
    records = run_dataset(data, "priorpose", model, "val", None, progress=progress,
                          overrides={"device": s.device}).records
    write_results(records, out / "report" / "results")
    result = evaluate(records)
    write_report(result, out / "report", evaluate(records, iou="exact"))
    info["eval_s"] = round(time.perf_counter() - t, 1)
    info["val"] = {k: (None if v is None else round(float(v), 4))
                   for k, v in result.headline().items()}
    (out / "recipe.json").write_text(json.dumps(info, indent=2))
    return info
