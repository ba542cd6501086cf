"""Checkpoints: weights as safetensors, the run config as JSON, resume state, SHA-256 sidecars.

Layout of a run folder::

    RUN/config.json                    the resolved run config (also inside every checkpoint)
    RUN/log.csv, RUN/val.csv           training and validation logs
    RUN/checkpoints/step_000300/       one checkpoint, written as a temporary folder + rename
        model.safetensors              weights; header metadata holds the config JSON, step and
                                       model name (``priorpose.cpu-small``, the registry's)
        model.safetensors.sha256       ``sha256sum`` format: ``<hex>  model.safetensors``
        state.pt                       optimizer, scheduler, grad scaler, step, RNG states
        state.pt.sha256
    RUN/checkpoints/last.json          ``{"step": 300, "dir": "step_000300"}`` (atomic replace)

A checkpoint folder appears complete or not at all (``os.replace`` of a finished temporary
folder), and ``last.json`` is replaced only after its folder exists, so killing training at
any moment leaves the previous checkpoint usable. An *inference checkpoint*
(:func:`export_inference`) is a single ``.safetensors`` file (weights, optionally fp16, with the
config in the header) plus its ``.sha256`` sidecar.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from priorpose.core.files import make_readable
from priorpose.errors import CheckpointError

__all__ = [
    "FORMAT",
    "sha256_file",
    "write_sha256",
    "verify_sha256",
    "save_weights",
    "load_checkpoint",
    "checkpoint_info",
    "load_state_dict_into",
    "save_training_checkpoint",
    "find_last_checkpoint",
    "checkpoint_candidates",
    "set_aside_corrupt",
    "load_training_state",
    "export_inference",
]

FORMAT = "priorpose-checkpoint/1"
WEIGHTS = "model.safetensors"
STATE = "state.pt"
LAST = "last.json"


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        make_readable(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_sha256(path: str | Path) -> Path:
    """Write ``PATH.sha256`` (``sha256sum -c`` compatible) and return its path."""
    path = Path(path)
    side = _sidecar(path)
    _atomic_write_bytes(side, f"{sha256_file(path)}  {path.name}\n".encode())
    return side


def verify_sha256(path: str | Path) -> None:
    """Check ``path`` against its sidecar.

    Raises:
        CheckpointError: the file or its sidecar is missing, or the digest differs.
    """
    path = Path(path)
    side = _sidecar(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint file {path} does not exist")
    if not side.is_file():
        raise CheckpointError(
            f"checkpoint file {path} has no SHA-256 sidecar {side.name}; re-export it with "
            "priorpose.train.export_inference, or load with verify=False if you trust it"
        )
    text = side.read_text().split()
    expected = text[0].lower() if text else ""
    actual = sha256_file(path)
    if actual != expected:
        raise CheckpointError(
            f"checkpoint file {path} is corrupt: SHA-256 {actual} does not match {expected} "
            f"recorded in {side.name}"
        )


def save_weights(
    path: str | Path,
    state_dict: dict[str, torch.Tensor],
    config: dict[str, Any],
    *,
    step: int = 0,
    dtype: torch.dtype | None = None,
    model_name: str | None = None,
) -> Path:
    """Write weights + config atomically to a ``.safetensors`` file and its ``.sha256``.

    Args:
        path: the output file.
        state_dict: name -> tensor (moved to CPU, made contiguous; shared storage is copied).
        config: a JSON-able dict stored in the file's header under ``"config"``.
        step: the training step, stored in the header.
        dtype: cast floating-point tensors to this dtype (``torch.float16`` for shipping).
        model_name: the ``family.tag`` name stored in the header under ``"model"``
            (:mod:`priorpose.models.registry`); None leaves it out.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for k, v in state_dict.items():
        t = v.detach().to("cpu")
        if dtype is not None and t.is_floating_point():
            t = t.to(dtype)
        tensors[k] = t.contiguous().clone()
    meta = {"format": FORMAT, "config": json.dumps(config, sort_keys=True), "step": str(step)}
    if model_name is not None:
        meta["model"] = str(model_name)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=meta)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        make_readable(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    write_sha256(path)
    return path


def _resolve_weights(path: Path) -> Path:
    """A run folder -> its last checkpoint's weights; a checkpoint folder -> its weights."""
    if path.is_dir():
        if (path / WEIGHTS).is_file():
            return path / WEIGHTS
        last = find_last_checkpoint(path)
        if last is None:
            raise CheckpointError(f"{path} holds no checkpoint (no {WEIGHTS}, no checkpoints/)")
        return last / WEIGHTS
    return path


def load_checkpoint(
    path: str | Path, *, verify: bool = True, device: str = "cpu"
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``(state_dict, config_dict)`` of a checkpoint; the config's ``_step`` is the header's
    step and ``_model`` its model name (absent in files written before names were recorded).

    Args:
        path: a ``.safetensors`` file (inference export or a checkpoint's weights), a checkpoint
            folder, or a run folder (its last checkpoint).
        verify: check the SHA-256 sidecar first.
        device: where to put the tensors.

    Raises:
        CheckpointError: missing file, SHA-256 mismatch (naming the file), or not a priorpose
            checkpoint.
    """
    weights = _resolve_weights(Path(path))
    if verify:
        verify_sha256(weights)
    elif not weights.is_file():
        raise CheckpointError(f"checkpoint file {weights} does not exist")
    try:
        from safetensors import safe_open

        with safe_open(str(weights), framework="pt") as f:
            meta = f.metadata() or {}
        state = load_file(str(weights), device=device)
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(
            f"checkpoint file {weights} is not a valid safetensors file: {e}"
        ) from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(
            f"checkpoint file {weights} is not a priorpose checkpoint (format "
            f"{meta.get('format')!r}, expected {FORMAT!r})"
        )
    config = json.loads(meta.get("config", "{}"))
    config.setdefault("_step", int(meta.get("step", 0)))
    if meta.get("model"):
        config["_model"] = meta["model"]
    return state, config


def checkpoint_info(path: str | Path) -> dict[str, Any]:
    """Which weights a checkpoint holds, for records of results (e.g. ``poses.json``).

    Returns:
        ``{"name", "file", "sha256", "step", "model"}``: ``name`` is the file's stem
        (``priorpose-cpu-small``), or ``<run folder>/<step folder>`` for a training run's
        weights; ``sha256`` the weights' digest (the version: it changes with every release of
        a shipped model); ``step`` the training step recorded in the header (0 if none);
        ``model`` the registry name recorded in the header (None if none).

    Raises:
        CheckpointError: the file does not exist or is not a safetensors file.
    """
    weights = _resolve_weights(Path(path))
    if not weights.is_file():
        raise CheckpointError(f"checkpoint file {weights} does not exist")
    try:
        from safetensors import safe_open

        with safe_open(str(weights), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint file {weights} is not a valid safetensors file: {e}"
                              ) from None
    name = weights.stem
    if weights.name == WEIGHTS and weights.parent.parent.name == "checkpoints":
        name = f"{weights.parent.parent.parent.name}/{weights.parent.name}"
    return {"name": name, "file": str(weights.resolve()), "sha256": sha256_file(weights),
            "step": int(meta.get("step", 0)), "model": meta.get("model") or None}


def load_state_dict_into(
    module: torch.nn.Module, state_dict: dict[str, torch.Tensor], *, source: str = "checkpoint"
) -> None:
    """Load weights into ``module`` strictly, casting to each parameter's dtype.

    Raises:
        CheckpointError: keys missing or unexpected, or shapes differ; the message lists them
            (the checkpoint was made with another architecture or config).
    """
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = sorted(
        f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(own) & set(state_dict)
        if tuple(own[k].shape) != tuple(state_dict[k].shape)
    )
    if missing or unexpected or shapes:

        def _few(xs: list[str]) -> str:
            return ", ".join(xs[:12]) + (f", ... ({len(xs)} in all)" if len(xs) > 12 else "")

        parts = []
        if missing:
            parts.append(f"missing keys [{_few(missing)}]")
        if unexpected:
            parts.append(f"unexpected keys [{_few(unexpected)}]")
        if shapes:
            parts.append(f"shape mismatches [{_few(shapes)}]")
        raise CheckpointError(
            f"{source} does not match the model architecture: " + "; ".join(parts)
            + ". Build the model from the checkpoint's own config (load_checkpoint returns it)."
        )
    cast = {k: v.to(dtype=own[k].dtype) for k, v in state_dict.items()}
    module.load_state_dict(cast, strict=True)


def _step_dir_name(step: int) -> str:
    return f"step_{step:06d}"


def save_training_checkpoint(
    run_dir: str | Path,
    step: int,
    model_state: dict[str, torch.Tensor],
    config: dict[str, Any],
    train_state: dict[str, Any],
    *,
    keep_last: int = 2,
    keep_every: int = 0,
    model_name: str | None = None,
) -> Path:
    """Write ``RUN/checkpoints/step_NNNNNN/`` atomically, point ``last.json`` at it, prune.

    Args:
        run_dir: the run folder.
        step: optimizer steps done.
        model_state: the (unwrapped) model's state dict.
        config: the run config dict.
        train_state: optimizer / scheduler / scaler / RNG state for ``torch.save``
            (tensors, numbers, strings, lists and dicts only: it is loaded with
            ``weights_only=True``).
        keep_last: recent checkpoints kept (older ones are deleted), at least 1.
        keep_every: checkpoints whose step is a multiple of this are never deleted (0: none).
        model_name: the model's registry name, written into the weights' header.

    Returns:
        The checkpoint folder.
    """
    ckpt_root = Path(run_dir) / "checkpoints"
    ckpt_root.mkdir(parents=True, exist_ok=True)
    final = ckpt_root / _step_dir_name(step)
    tmp = Path(tempfile.mkdtemp(dir=ckpt_root, prefix=f".{final.name}."))
    try:
        save_weights(tmp / WEIGHTS, model_state, config, step=step, model_name=model_name)
        state_path = tmp / STATE
        torch.save({"step": step, **train_state}, state_path)
        write_sha256(state_path)
        if final.exists():  # re-written after a resume from an earlier checkpoint
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _atomic_write_bytes(ckpt_root / LAST, json.dumps({"step": step, "dir": final.name}).encode())
    _prune(ckpt_root, step, max(1, keep_last), keep_every)
    return final


def _complete_checkpoints(ckpt_root: Path) -> list[tuple[int, Path]]:
    out = []
    for d in ckpt_root.glob("step_*"):
        if d.is_dir() and (d / WEIGHTS).is_file() and (d / STATE).is_file():
            try:
                out.append((int(d.name[5:]), d))
            except ValueError:
                continue
    return sorted(out)


def _prune(ckpt_root: Path, current: int, keep_last: int, keep_every: int) -> None:
    ckpts = [(s, d) for s, d in _complete_checkpoints(ckpt_root) if s <= current]
    recent = {s for s, _ in ckpts[-keep_last:]}
    for s, d in ckpts:
        if s in recent or (keep_every and s % keep_every == 0):
            continue
        shutil.rmtree(d, ignore_errors=True)
    for stale in ckpt_root.glob(".step_*"):  # temporary folders of killed writes
        shutil.rmtree(stale, ignore_errors=True)


def find_last_checkpoint(run_dir: str | Path) -> Path | None:
    """The folder of a run's last complete checkpoint, or None when it has none.

    ``last.json`` is trusted when its folder is complete; otherwise the highest complete
    ``step_*`` folder is used.
    """
    ckpt_root = Path(run_dir) / "checkpoints"
    if not ckpt_root.is_dir():
        return None
    try:
        rec = json.loads((ckpt_root / LAST).read_text())
        d = ckpt_root / rec["dir"]
        if (d / WEIGHTS).is_file() and (d / STATE).is_file():
            return d
    except (OSError, ValueError, KeyError, TypeError):
        pass
    ckpts = _complete_checkpoints(ckpt_root)
    return ckpts[-1][1] if ckpts else None


def checkpoint_candidates(run_dir: str | Path) -> list[Path]:
    """A run's complete checkpoint folders to resume from, best first: the one ``last.json``
    names (when complete), then the others from the newest step down."""
    ckpt_root = Path(run_dir) / "checkpoints"
    if not ckpt_root.is_dir():
        return []
    found = [d for _, d in reversed(_complete_checkpoints(ckpt_root))]
    last = find_last_checkpoint(run_dir)
    return [last, *[d for d in found if d != last]] if last is not None else found


def set_aside_corrupt(ckpt_dir: str | Path) -> Path:
    """Rename a corrupt checkpoint folder to ``step_NNNNNN.corrupt[.k]`` (kept, never deleted,
    and no longer a resume candidate or in the way of a new checkpoint of that step)."""
    src = Path(ckpt_dir)
    dst = src.with_name(src.name + ".corrupt")
    k = 1
    while dst.exists():
        dst, k = src.with_name(f"{src.name}.corrupt.{k}"), k + 1
    os.replace(src, dst)
    return dst


def load_training_state(ckpt_dir: str | Path) -> dict[str, Any]:
    """The resume state of a checkpoint folder (SHA-256 verified, ``weights_only`` load)."""
    path = Path(ckpt_dir) / STATE
    verify_sha256(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # any unpickling failure means a corrupt checkpoint
        raise CheckpointError(f"checkpoint file {path} cannot be read: {e}") from None


def export_inference(
    run_dir: str | Path,
    out_path: str | Path,
    *,
    fp16: bool = False,
    max_mib: float | None = 20.0,
    name: str | None = None,
) -> Path:
    """Write an inference checkpoint: weights + config only (no optimizer state).

    Args:
        run_dir: a run folder (its last checkpoint), a checkpoint folder or a weights file.
        out_path: the ``.safetensors`` file to write (a ``.sha256`` sidecar is written too).
        fp16: store floating-point weights as float16 (half the size; loading casts back).
        max_mib: refuse to write a file larger than this (the package ships <= 20 MiB);
            None disables the check.
        name: the ``family.tag`` name written into the header (a release:
            ``priorpose.cpu-small-v7``; the family must run the network's variant); None keeps
            the run's header name (``priorpose.cpu-small``), if it has one.

    Raises:
        CheckpointError: no checkpoint, or the export is larger than ``max_mib``.
        ConfigError: ``name`` is not ``FAMILY.TAG`` of the network's family.
    """
    state, config = load_checkpoint(run_dir)
    model_name = config.pop("_model", None)
    if name is not None:
        from priorpose.models.registry import check_model_name

        model_name = check_model_name(name, config)
    step = int(config.pop("_step", 0))
    config = {k: v for k, v in config.items() if k != "train"} | {"trained_steps": step}
    out = Path(out_path)
    nbytes = sum(t.numel() * (2 if fp16 and t.is_floating_point() else t.element_size())
                 for t in state.values())
    if max_mib is not None and nbytes > max_mib * 2**20:
        hint = "" if fp16 else " Try fp16=True (--fp16)."
        raise CheckpointError(
            f"inference checkpoint would be {nbytes / 2**20:.1f} MiB, over the {max_mib} MiB "
            f"limit.{hint}"
        )
    return save_weights(out, state, config, step=step,
                        dtype=torch.float16 if fp16 else None, model_name=model_name)
