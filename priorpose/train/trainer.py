"""The training loop: AdamW, warm-up + cosine, clipping, AMP on GPU, DDP, exact resume.

Resuming guarantee: with the same run config and world size, a run killed at any moment and
resumed from its last checkpoint produces the same weights as an uninterrupted run (bitwise
on CPU), losing at most ``checkpoint_every`` steps of work. It rests on three facts:

- the data order of step ``k`` is a function of ``(seed, epoch)`` only
  (:class:`~priorpose.train.distributed.SeededShardSampler`); resuming at step ``k`` builds the
  epoch's batches and skips the ones already consumed without loading them;
- every sample is produced under global RNG seeds derived from ``(seed, epoch, index)``, and
  every step runs under torch seeds derived from ``(seed, step, rank)``, so augmentation and
  dropout do not depend on what ran before;
- optimizer, scheduler and grad-scaler states are checkpointed with the weights.
"""

from __future__ import annotations

import csv
import json
import math
import random
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from priorpose.errors import CheckpointError, ConfigError
from priorpose.models.io import NetOutputs, Targets, split_batch
from priorpose.train.checkpoint import (
    checkpoint_candidates,
    find_last_checkpoint,
    load_checkpoint,
    load_state_dict_into,
    load_training_state,
    save_training_checkpoint,
    set_aside_corrupt,
)
from priorpose.train.config import RunConfig, TrainConfig
from priorpose.train.distributed import DistInfo, SeededShardSampler, mix_seed

__all__ = ["Trainer", "TrainResult", "lr_factor", "cpu_supports_bf16", "RESUME_MUTABLE_KEYS"]

LossFn = Callable[[Any, Any], Mapping[str, torch.Tensor]]
#: a collated batch -> (the model's inputs, the loss's ground truth)
SplitFn = Callable[[Mapping[str, Any]], tuple[Any, Any]]

#: Config keys that may change between a run and its resumption (they do not affect weights).
RESUME_MUTABLE_KEYS = frozenset({
    "train.progress", "train.log_every", "train.val_every", "train.eval_map",
    "train.checkpoint_every", "train.keep_every", "train.keep_last",
    "data.num_workers", "data.val_roots", "data.val_subset", "data.max_val_samples",
    "train.max_minutes", "train.compile",
})


def cpu_supports_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AVX512-BF16 or AMX); else bf16 is emulated and
    slower than fp32, so ``train.amp: bf16`` trains in fp32 on it."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without the probes
        return False


def lr_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """Learning-rate multiplier of step ``step``: linear warm-up, then cosine to ``min_ratio``.

    >>> lr_factor(0, 100, 10, 0.0), lr_factor(10, 100, 10, 0.0), lr_factor(100, 100, 10, 0.0)
    (0.1, 1.0, 0.0)
    """
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


class _SeededItems(Dataset):
    """Wraps a dataset: item ``(epoch, i)`` is ``dataset[i]`` under seeds from (seed, epoch, i)."""

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset, self.seed = dataset, seed

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, i = key
        s = mix_seed(self.seed, epoch, i)
        random.seed(s)
        np.random.seed(s % 2**32)  # noqa: NPY002 - datasets may draw from the global RNG
        torch.manual_seed(s)
        return self.dataset[i]


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v
            for k, v in batch.items()}


def _param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0}]


@dataclass
class TrainResult:
    """What :meth:`Trainer.fit` did.

    Attributes:
        step: optimizer steps done in the run (including before a resume).
        start_step: the step this call started from (0, or the resumed checkpoint's).
        last_checkpoint: the folder of the last checkpoint written, or None.
        last_losses: the losses of the last logged step.
        samples_per_s: global training throughput of this call (samples / wall second).
        val: the last validation metrics.
    """

    step: int
    start_step: int
    last_checkpoint: Path | None
    last_losses: dict[str, float] = field(default_factory=dict)
    samples_per_s: float = 0.0
    val: dict[str, float] = field(default_factory=dict)


class Trainer:
    """Trains ``model`` with ``loss_fn`` on ``train_set``; writes a run folder.

    Args:
        model: the network; ``model(inputs) -> outputs``.
        loss_fn: ``loss_fn(outputs, targets) -> dict`` of scalar tensors with key ``"total"``.
        train_set: a map-style dataset of dicts of tensors (default collate).
        config: the run config (``config.train`` drives the loop; the whole of it is stored in
            every checkpoint).
        run_dir: the run folder (created).
        val_set: optional validation dataset (val loss, plus pose accuracy when
            ``config.train.eval_map``).
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:K"`` (with DDP the local rank picks the GPU).
        dist_info: the data-parallel group (:func:`~priorpose.train.distributed.init_distributed`).
        model_config: the resolved model config stored in checkpoints (default
            ``config.model``), so :func:`~priorpose.train.checkpoint.load_checkpoint` returns
            what is needed to rebuild the network.
        model_name: the model's registry name (``priorpose.cpu-small``), written into every
            checkpoint's header (:func:`~priorpose.models.registry.resolve_network_config`).
        split: ``split(batch) -> (inputs, targets)``, the one place a collated batch is told
            apart into what the model sees and what the loss compares to; default
            :func:`~priorpose.models.io.split_batch` (``NetInputs``, ``Targets``).
    """

    def __init__(
        self,
        model: nn.Module,
        loss_fn: LossFn,
        train_set: Dataset,
        config: RunConfig,
        run_dir: str | Path,
        *,
        val_set: Dataset | None = None,
        device: str = "cpu",
        dist_info: DistInfo | None = None,
        model_config: dict[str, Any] | None = None,
        model_name: str | None = None,
        split: SplitFn = split_batch,
    ):
        self.cfg = config
        self.split = split
        self.model_name = model_name
        self.tc: TrainConfig = config.train
        self.dist = dist_info or DistInfo()
        if device.startswith("cuda") and self.dist.world_size > 1:
            device = f"cuda:{self.dist.local_rank}"
        self.device = torch.device(device)
        self.run_dir = Path(run_dir)
        self.train_set, self.val_set = train_set, val_set
        self.loss_fn = loss_fn
        self.config_dict = config.to_dict()
        if model_config is not None:
            self.config_dict["model"] = json.loads(json.dumps(model_config))
        if self.tc.deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
        self.model = model.to(self.device)
        self.optimizer = torch.optim.AdamW(
            _param_groups(self.model, self.tc.weight_decay), lr=self.tc.lr,
            betas=self.tc.betas,
        )
        tc = self.tc
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer,
            lambda s: lr_factor(s, tc.steps, tc.warmup_steps, tc.min_lr_ratio),
        )
        cuda = self.device.type == "cuda"
        self.amp_dtype = None
        if tc.amp == "bf16" and (cuda or cpu_supports_bf16()):
            self.amp_dtype = torch.bfloat16
        elif cuda and tc.amp == "fp16":
            self.amp_dtype = torch.float16
        self.scaler = torch.amp.GradScaler("cuda") if self.amp_dtype == torch.float16 else None
        groups = None
        if config.data.group_by_frame:
            if not hasattr(train_set, "frame_groups"):
                raise ConfigError("data.group_by_frame needs a dataset with frame_groups(); "
                                  f"{type(train_set).__name__} has none")
            groups = train_set.frame_groups()
        strata = None
        if config.data.root_weights is not None:
            if not hasattr(train_set, "root_groups"):
                raise ConfigError("data.root_weights needs a dataset with root_groups(); "
                                  f"{type(train_set).__name__} has none")
            strata = train_set.root_groups()
            if not all(getattr(train_set, "root_sizes", [1])):
                raise ConfigError(
                    f"data.root_weights: a train root has no objects (objects per root "
                    f"{train_set.root_sizes} for {config.data.train_roots})")
        self.sampler = SeededShardSampler(
            len(train_set), tc.batch_size, tc.seed, self.dist.rank, self.dist.world_size,  # type: ignore[arg-type]
            groups=groups, strata=strata,
            shares=config.data.root_weights if strata is not None else None,
        )
        self.step = 0
        self._wrapped: nn.Module = self.model

    # ------------------------------------------------------------------ state
    def _train_state(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "world_size": self.dist.world_size,
            "batch_size": self.tc.batch_size,
        }
        if self.scaler is not None:
            state["scaler"] = self.scaler.state_dict()
        return state

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the current step (rank 0 only; returns its folder)."""
        if not self.dist.is_main:
            return None
        return save_training_checkpoint(
            self.run_dir, self.step, self.model.state_dict(), self.config_dict,
            self._train_state(), keep_last=self.tc.keep_last, keep_every=self.tc.keep_every,
            model_name=self.model_name,
        )

    def _check_resumable(self, stored: dict[str, Any]) -> None:
        now, then = _flatten(self.config_dict), _flatten(
            {k: v for k, v in stored.items() if not k.startswith("_")}
        )
        # a key added to the config after the run was made reads as its default there
        defaults = _flatten({k: v for k, v in RunConfig().to_dict().items()
                             if k in ("data", "train")})
        then = {**{k: v for k, v in defaults.items() if k not in then}, **then}
        diff = sorted(k for k in set(now) | set(then)
                      if now.get(k) != then.get(k) and k not in RESUME_MUTABLE_KEYS
                      and k != "name")
        if diff:
            detail = ", ".join(f"{k}: {then.get(k)!r} -> {now.get(k)!r}" for k in diff[:10])
            raise ConfigError(
                f"cannot resume {self.run_dir}: the config differs from the run's ({detail}). "
                f"Only {sorted(RESUME_MUTABLE_KEYS)} may change; use a new --out for a new run."
            )

    def resume(self) -> bool:
        """Load the run folder's last valid checkpoint, if any. Returns whether one was loaded.

        A checkpoint whose files fail their SHA-256 or cannot be read (a disk error, a copy
        cut short) is renamed ``step_NNNNNN.corrupt`` with a warning and the previous one is
        used; :class:`~priorpose.errors.CheckpointError` when every checkpoint is corrupt.
        """
        candidates = checkpoint_candidates(self.run_dir)
        if not candidates:
            return False
        bad: list[str] = []
        for ckpt in candidates:
            try:
                weights, stored = load_checkpoint(ckpt)
                state = load_training_state(ckpt)
            except CheckpointError as e:
                bad.append(f"{ckpt.name}: {e}")
                continue
            break
        else:
            raise CheckpointError(f"cannot resume {self.run_dir}: every checkpoint is corrupt "
                                  f"({'; '.join(bad)})")
        self._check_resumable(stored)
        if bad and self.dist.is_main:
            for c in candidates[:len(bad)]:
                moved = set_aside_corrupt(c)
                warnings.warn(f"checkpoint {c} is corrupt, kept as {moved.name}; resuming from "
                              f"{ckpt.name} instead", stacklevel=2)
        load_state_dict_into(self.model, {k: v.to(self.device) for k, v in weights.items()},
                             source=str(ckpt))
        if int(state.get("world_size", 1)) != self.dist.world_size:
            warnings.warn(
                f"resuming a run made with {state.get('world_size')} processes on "
                f"{self.dist.world_size}: the data order after the resume differs",
                stacklevel=2,
            )
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.scaler is not None and "scaler" in state:
            self.scaler.load_state_dict(state["scaler"])
        torch.set_rng_state(state["torch_rng"])
        self.step = int(state["step"])
        return True

    # ------------------------------------------------------------------ logging
    def _open_log(self, name: str, fields: list[str]) -> tuple[Any, csv.DictWriter] | None:
        """Open a CSV log for appending, dropping rows after the current step (resume)."""
        if not self.dist.is_main:
            return None
        path = self.run_dir / name
        rows: list[dict[str, str]] = []
        if path.is_file():
            with open(path, newline="") as f:
                rd = csv.DictReader(f)
                old = rd.fieldnames or []
                rows = [r for r in rd if int(r.get("step", 0) or 0) <= self.step]
            fields = old + [k for k in fields if k not in old]
        f = open(path, "w+", newline="")  # noqa: SIM115 - closed in fit()
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        f.flush()
        return f, w

    def _reduce_mean(self, values: dict[str, float]) -> dict[str, float]:
        if self.dist.world_size <= 1 or not values:
            return values
        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64,
                         device=self.device if self.device.type == "cuda" else "cpu")
        dist.all_reduce(t)
        return {k: float(v) / self.dist.world_size for k, v in zip(keys, t.tolist())}

    # ------------------------------------------------------------------ loop
    def _loader(self, epoch: int, skip: int) -> DataLoader:
        batches = [[(epoch, i) for i in b] for b in self.sampler.batches(epoch)[skip:]]
        nw = self.cfg.data.num_workers
        return DataLoader(
            _SeededItems(self.train_set, self.tc.seed), batch_sampler=batches, num_workers=nw,
            pin_memory=self.device.type == "cuda", persistent_workers=False,
        )

    def _train_step(self, batch: dict[str, Any]) -> dict[str, float]:
        torch.manual_seed(mix_seed(self.tc.seed, self.step, self.dist.rank, 7))
        self._wrapped.train()
        inputs, targets = self.split(batch)
        with torch.autocast(self.device.type, dtype=self.amp_dtype or torch.float32,
                            enabled=self.amp_dtype is not None):
            outputs = self._wrapped(inputs)
            losses = self.loss_fn(outputs, targets)
        total = losses["total"]
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite loss {float(total)} at step {self.step}")
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(total.float()).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            total.backward()
        grad_norm = (torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.tc.grad_clip)
                     if self.tc.grad_clip > 0 else torch.tensor(0.0))
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        self.scheduler.step()
        out = {k: float(v.detach()) for k, v in losses.items() if torch.is_tensor(v)}
        out["grad_norm"] = float(grad_norm)
        return out

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Mean val losses (``val/<key>``) and, with ``eval_map``, pose accuracies."""
        if self.val_set is None:
            return {}
        self.model.eval()
        n = len(self.val_set)  # type: ignore[arg-type]
        limit = self.cfg.data.max_val_samples or n
        idx = list(range(min(n, limit)))
        bs = self.tc.batch_size
        loader = DataLoader(
            _SeededItems(self.val_set, self.tc.seed + 1),
            batch_sampler=[[(0, i) for i in idx[j:j + bs]] for j in range(0, len(idx), bs)],
            num_workers=self.cfg.data.num_workers,
        )
        sums: dict[str, float] = {}
        count = 0
        pose_hits: dict[str, list[bool]] = {}
        for raw in loader:
            batch = _to_device(raw, self.device)
            inputs, targets = self.split(batch)
            with torch.autocast(self.device.type, dtype=self.amp_dtype or torch.float32,
                                enabled=self.amp_dtype is not None):
                outputs = self.model(inputs)
                losses = self.loss_fn(outputs, targets)
            b = int(next(iter(v for v in batch.values() if torch.is_tensor(v))).shape[0])
            for k, v in losses.items():
                if torch.is_tensor(v):
                    sums[k] = sums.get(k, 0.0) + float(v) * b
            count += b
            if self.tc.eval_map:
                _pose_accuracy(outputs, targets, pose_hits)
        self.model.train()
        out = {f"val/{k}": v / max(count, 1) for k, v in sums.items()}
        out.update({f"val/{k}": float(np.mean(v)) for k, v in pose_hits.items() if v})
        return out

    def fit(self, *, resume: bool = False, max_steps: int | None = None) -> TrainResult:
        """Train until ``config.train.steps`` (or ``max_steps``, whichever is first).

        Args:
            resume: continue from the run folder's last checkpoint when there is one
                (starting fresh when there is none, so ``--resume`` is safe on first launch).
            max_steps: stop at this global step (the schedule still spans ``train.steps``).
        """
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            self.resume()
        elif find_last_checkpoint(self.run_dir) is not None:
            raise ConfigError(
                f"{self.run_dir} already holds a run; pass resume=True (--resume) to continue "
                "it or choose another run folder (--out)"
            )
        if self.dist.is_main:
            (self.run_dir / "config.json").write_text(json.dumps(self.config_dict, indent=2))
        if self.dist.world_size > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self._wrapped = DDP(
                self.model,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=self.tc.find_unused_parameters,
            )
        if self.tc.compile:
            from priorpose.models.ops import exclude_from_compile

            exclude_from_compile()
            self._wrapped = torch.compile(self._wrapped)
        start = self.step
        stop = min(self.tc.steps, max_steps) if max_steps is not None else self.tc.steps
        log = self._open_log("log.csv", ["step", "epoch", "lr", "samples_per_s", "time_s"])
        val_log = self._open_log("val.csv", ["step"])
        bar = None
        if self.dist.is_main and self.tc.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=stop, initial=start, desc=f"train {self.cfg.name}", unit="step")
        global_bs = self.tc.batch_size * self.dist.world_size
        t0 = t_win = time.perf_counter()
        n_win = 0
        last_ckpt: Path | None = None
        losses: dict[str, float] = {}
        val: dict[str, float] = {}
        try:
            while self.step < stop:
                epoch, skip = divmod(self.step, self.sampler.batches_per_epoch)
                for raw in self._loader(epoch, skip):
                    losses = self._train_step(_to_device(raw, self.device))
                    self.step += 1
                    n_win += 1
                    if self.step % self.tc.log_every == 0 or self.step == stop:
                        losses = self._reduce_mean(losses)
                        now = time.perf_counter()
                        sps = n_win * global_bs / max(now - t_win, 1e-9)
                        t_win, n_win = now, 0
                        if log is not None:
                            self._write_row(log, {"step": self.step, "epoch": epoch,
                                                  "lr": self.scheduler.get_last_lr()[0],
                                                  "samples_per_s": round(sps, 3),
                                                  "time_s": round(now - t0, 3), **losses})
                        if bar is not None:
                            bar.set_postfix(loss=f"{losses['total']:.4f}",
                                            samples_s=f"{sps:.1f}", refresh=False)
                    if bar is not None:
                        bar.update(1)
                    if self.tc.val_every and self.step % self.tc.val_every == 0:
                        val = self._validate_main()
                        if val_log is not None and val:
                            self._write_row(val_log, {"step": self.step, **val})
                    out_of_time = self._out_of_time(t0)
                    if (self.step % self.tc.checkpoint_every == 0 or self.step == stop
                            or out_of_time):
                        last_ckpt = self.save_checkpoint() or last_ckpt
                    if self.step >= stop or out_of_time:
                        stop = self.step
                        break
        finally:
            if bar is not None:
                bar.close()
            for lg in (log, val_log):
                if lg is not None:
                    lg[0].close()
        if self.dist.world_size > 1:
            dist.barrier()
        elapsed = time.perf_counter() - t0
        return TrainResult(self.step, start, last_ckpt, losses,
                           (self.step - start) * global_bs / max(elapsed, 1e-9), val)

    def _out_of_time(self, t0: float) -> bool:
        """``train.max_minutes`` is reached (the same answer on every rank)."""
        if self.tc.max_minutes <= 0:
            return False
        late = time.perf_counter() - t0 >= 60.0 * self.tc.max_minutes
        if self.dist.world_size > 1:
            flag = torch.tensor([float(late)], device=self.device if self.device.type == "cuda"
                                else "cpu")
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
            late = bool(flag.item() > 0)
        return late

    def _validate_main(self) -> dict[str, float]:
        val = self.validate() if self.dist.is_main else {}
        if self.dist.world_size > 1:
            dist.barrier()
        return val

    @staticmethod
    def _write_row(log: tuple[Any, csv.DictWriter], row: dict[str, Any]) -> None:
        """Append ``row`` to a CSV log; new keys extend the header, keeping the rows so far."""
        f, w = log
        missing = [k for k in row if k not in (w.fieldnames or [])]
        if missing:
            f.flush()
            f.seek(0)
            kept = list(csv.DictReader(f))
            f.seek(0)
            f.truncate()
            w.fieldnames = list(w.fieldnames or []) + missing
            w.writeheader()
            w.writerows(kept)
        w.writerow(row)
        f.flush()


def _pose_accuracy(outputs: Any, targets: Any, hits: dict[str, list[bool]]) -> None:
    """Per-object pose accuracy at the NOCS thresholds (GT boxes, so no detection matching);
    nothing for a model and targets other than :class:`NetOutputs` and :class:`Targets`."""
    if not (isinstance(outputs, NetOutputs) and isinstance(targets, Targets)):
        return
    from priorpose.core.pose_error import pose_error

    for i in range(outputs.rotation.shape[0]):
        mats = []
        for src in (outputs, targets):
            m = np.eye(4)
            s = float(torch.linalg.norm(src.size[i].float()))
            m[:3, :3] = s * src.rotation[i].float().cpu().numpy()
            m[:3, 3] = src.translation[i].float().cpu().numpy()
            mats.append(m)
        deg, cm, _ = pose_error(mats[0], mats[1], symmetric=bool(int(targets.sym[i])))
        for name, (d, c) in {"acc_5deg2cm": (5, 2), "acc_5deg5cm": (5, 5),
                             "acc_10deg2cm": (10, 2), "acc_10deg5cm": (10, 5)}.items():
            hits.setdefault(name, []).append(deg <= d and cm <= c)
