"""The CPU benchmarks behind ``priorpose bench model|fusion|train`` (the CLI parses the
options and prints the rows; :mod:`priorpose.cli.bench_cmd` documents each benchmark).

- :func:`bench_model`: forward latency per object (B=1, B=8) and training samples/s of model
  presets on random inputs of their sizes (:func:`priorpose.models.export.example_inputs`).
- :func:`bench_fusion`: seeded against dense fusion at growing token counts, time and peak
  memory, each in a fresh subprocess.
- :func:`bench_train`: end-to-end ``priorpose train`` throughput per setting.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["TOKENS", "TRAIN_SETTINGS", "bench_model", "bench_fusion", "bench_train"]

TOKENS = (768, 1536, 3072, 6144)


def _targets(inputs: Any, gen: Any) -> Any:
    """Random ground truth (:class:`~priorpose.models.io.Targets`) for ``inputs``."""
    import numpy as np
    import torch

    from priorpose.geometry.rotations import random_rotation
    from priorpose.models.io import Targets

    rng = np.random.default_rng(0)
    B, N = inputs.points.shape[:2]
    R = torch.stack([torch.as_tensor(random_rotation(rng), dtype=torch.float32)
                     for _ in range(B)])
    size = torch.rand(B, 3, generator=gen) * 0.2 + 0.05
    return Targets(rotation=R, translation=inputs.points.mean(1), size=size,
                   nocs=torch.rand(B, N, 3, generator=gen) - 0.5,
                   sym=torch.zeros(B, dtype=torch.long), points=inputs.points,
                   model=torch.rand(B, 1024, 3, generator=gen) - 0.5, scale=size.norm(dim=1))


def bench_model(presets: list[str], repeats: int = 3, train_steps: int = 3) -> list[dict]:
    """Latency (ms) per object and per batch of 8, and training samples/s, per preset."""
    import torch

    from priorpose.losses import LossConfig, PriorPoseLoss
    from priorpose.models.export import example_inputs
    from priorpose.models.priorpose_net import PriorPoseNet, get_preset
    from priorpose.timing import mean_seconds

    rows = []
    for name in presets:
        cfg = get_preset(name)
        torch.manual_seed(0)
        gen = torch.Generator().manual_seed(0)
        net = PriorPoseNet(cfg).eval()
        b1, b8 = example_inputs(cfg, 1, generator=gen), example_inputs(cfg, 8, generator=gen)
        with torch.inference_mode():
            t1 = mean_seconds(lambda b=b1, net=net: net(b), repeats)
            t8 = mean_seconds(lambda b=b8, net=net: net(b), repeats)
        loss = PriorPoseLoss(LossConfig())
        targets = _targets(b8, gen)
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        net.train()

        def step(net=net, x=b8, targets=targets, opt=opt, loss=loss):
            out = loss(net(x), targets)["total"]
            opt.zero_grad()
            out.backward()
            opt.step()

        ts = mean_seconds(step, train_steps)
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
    from priorpose.timing import mean_seconds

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
        t = mean_seconds(lambda: f(*x), repeats, warmup=0)
    if before is None or peak is None:  # no /proc: fall back to the lifetime peak
        before, peak = 0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"fusion": fusion, "tokens": L, "forward_ms": 1000 * t,
            "peak_rss_delta_MiB": (peak - before) / 1024}


def bench_fusion(tokens=TOKENS, repeats: int = 2) -> list[dict]:
    """Seeded vs dense fusion, B=1, each (fusion, L) in a fresh subprocess."""
    rows = []
    for L in tokens:
        for fusion in ("seeded", "dense"):
            code = ("import json,sys; from priorpose.experiments.bench import _fusion_once; "
                    f"print(json.dumps(_fusion_once({fusion!r}, {L}, {repeats})))")
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
            if res.returncode:
                rows.append({"fusion": fusion, "tokens": L,
                             "error": res.stderr.strip().splitlines()[-1:]})
            else:
                rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return rows
