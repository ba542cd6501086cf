"""Training configuration: four sections (data, model, loss, train) read from YAML.

A config file looks like ``priorpose/configs/train/cpu-small.yaml``::

    data:  {train_roots: [data/synthnocs/train], val_roots: [data/synthnocs/val]}
    model: {name: priorpose.cpu-small}           # a model name (or preset: cpu-small) plus
                                                 # ModelConfig overrides
    loss:  {}                                    # LossConfig fields
    train: {steps: 2000, batch_size: 16, lr: 1.0e-3, checkpoint_every: 200, seed: 0}

Unknown keys raise :class:`~priorpose.errors.ConfigError` naming the key and the valid keys.
The ``model`` and ``loss`` sections are validated by the model and loss owners' dataclasses
when the model is built; ``data`` and ``train`` are validated here. ``--set key.sub=value``
overrides (:func:`apply_overrides`) parse the value as YAML, so ``train.lr=3e-4`` is a float
and ``data.augment=false`` a bool.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from priorpose.checks import dataclass_from_dict
from priorpose.core.yaml_values import load_yaml, parse_assignment
from priorpose.errors import ConfigError, UnknownNameError

__all__ = [
    "DataConfig",
    "TrainConfig",
    "RunConfig",
    "apply_overrides",
    "list_train_configs",
    "load_run_config",
]

SECTIONS = ("data", "model", "loss", "train")


@dataclass
class DataConfig:
    """Where the training samples come from and how they are made.

    Attributes:
        train_roots: NOCS-format dataset folders used for training (``priorpose synth`` output).
        val_roots: folders used for validation; empty disables validation.
        train_subset, val_subset: keep frames whose subset starts with this (``""``: all), as
            :func:`priorpose.data.nocs_format.list_frames` (e.g. ``"CAMERA/train"``).
        n_points: observed points per object (N); None takes the model config's ``n_obs``.
        crop_size: side of the RGB crop (S, pixels); None takes the model's ``crop_size``.
        augment: random augmentation of training samples (off for validation).
        num_workers: DataLoader worker processes.
        max_val_samples: validation samples used per validation (0 = all).
        priors_dir: folder of category priors (``.npz``); None uses the shipped defaults.
        mask_prob, mask_dilate_px, mask_erode_px: training-mask perturbation
            (:class:`~priorpose.data.samples.Augment`); 0 trains on exact masks.
        outlier_factor: mask-pixel outlier removal of the observation (None: off); set the
            estimator's ``outlier_factor`` to the same value.
        group_by_frame: draw the objects of a frame consecutively (see
            :class:`~priorpose.train.distributed.SeededShardSampler`); about 2x faster data
            loading, batches hold whole frames. False: an object-level shuffle. Without
            effect on speed when the sample cache is on.
        root_weights: the share of each of ``train_roots`` in every epoch, e.g. ``[3, 1]`` for
            ``[CAMERA/train, Real/train]`` (SPD's 3:1 CAMERA25:REAL275 mix; the smaller set's
            objects repeat within an epoch); None: every object once per epoch. Not with
            ``group_by_frame``.
        hidden_handle_symmetric: mugs whose handle is hidden are trained as symmetric about y
            (rotation loss and canonical labels), as the evaluation scores them.
        sample_cache: ``"auto"`` (or true: the default folder,
            :func:`~priorpose.data.sample_cache.default_cache_dir`), a folder, or ``"off"``
            (or false):
            where the training set's object index and extracted observations are cached
            (:mod:`priorpose.data.sample_cache`); the index of the validation set too.
        sample_cache_variants: observations cached per object when masks are perturbed (the
            exact mask plus this minus one perturbed masks).
        sample_cache_max_gib: the most the cache folder's sample caches may hold together,
            GiB: when a run opens its cache, the least recently used others are removed
            beyond it (:func:`~priorpose.data.sample_cache.prune_sample_caches`; the one in
            use is always kept). None: never remove any.
    """

    train_roots: list[str] = field(default_factory=lambda: ["data/synthnocs/train"])
    val_roots: list[str] = field(default_factory=list)
    train_subset: str = ""
    val_subset: str = ""
    n_points: int | None = None
    crop_size: int | None = None
    augment: bool = True
    num_workers: int = 0
    max_val_samples: int = 256
    priors_dir: str | None = None
    group_by_frame: bool = False
    mask_prob: float = 0.0
    mask_dilate_px: int = 0
    mask_erode_px: int = 0
    outlier_factor: float | None = None
    root_weights: list[float] | None = None
    hidden_handle_symmetric: bool = False
    sample_cache: str | bool = "auto"
    sample_cache_variants: int = 4
    sample_cache_max_gib: float | None = 8.0

    def __post_init__(self) -> None:
        if isinstance(self.sample_cache, bool):  # YAML reads a bare off/false as False
            self.sample_cache = "auto" if self.sample_cache else "off"
        if not isinstance(self.sample_cache, str) or not self.sample_cache:
            raise ConfigError("data.sample_cache must be 'auto', 'off' or a folder, got "
                              f"{self.sample_cache!r}")
        if self.root_weights is not None:
            w = self.root_weights
            if (not isinstance(w, (list, tuple)) or len(w) != len(self.train_roots)
                    or not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0
                               for x in w)):
                raise ConfigError(
                    f"data.root_weights must be one positive number per train root "
                    f"({len(self.train_roots)}: {self.train_roots}), got {w!r}; e.g. [3, 1]")
            if self.group_by_frame:
                raise ConfigError("data.root_weights does not combine with data.group_by_frame: "
                                  "set one of them")
            self.root_weights = [float(x) for x in w]
        m = self.sample_cache_max_gib
        if m is not None and (isinstance(m, bool) or not isinstance(m, (int, float))
                              or not math.isfinite(m) or m < 0):
            raise ConfigError("data.sample_cache_max_gib must be a size in GiB (>= 0) or null, "
                              f"got {m!r}")
        if self.sample_cache_variants < 1:
            raise ConfigError("data.sample_cache_variants must be >= 1, got "
                              f"{self.sample_cache_variants}")

    def cache_folder(self) -> Path | None:
        """The sample-cache folder this config names, or None for ``"off"``."""
        if self.sample_cache == "off":
            return None
        if self.sample_cache == "auto":
            from priorpose.data.sample_cache import default_cache_dir

            return default_cache_dir()
        return Path(self.sample_cache)


@dataclass
class TrainConfig:
    """The optimisation loop.

    Attributes:
        steps: optimizer steps in the whole run (the schedule's length).
        batch_size: samples per step *per process* (the global batch is ``batch_size * world``).
        lr: peak learning rate of AdamW.
        weight_decay: AdamW decoupled weight decay (not applied to biases and norm weights).
        betas: AdamW betas.
        warmup_steps: linear warm-up from 0 to ``lr``.
        min_lr_ratio: the cosine ends at ``lr * min_lr_ratio``.
        grad_clip: max global gradient norm (0 disables clipping).
        amp: ``"off"``, ``"bf16"`` or ``"fp16"``. On CUDA as named; on a CPU ``"bf16"``
            autocasts where the CPU has native bf16 (AVX512-BF16 or AMX,
            :func:`~priorpose.train.trainer.cpu_supports_bf16`) and runs fp32 elsewhere;
            ``"fp16"`` is CUDA only.
        seed: seeds data order, augmentation and initialisation.
        deterministic: ``torch.use_deterministic_algorithms`` (CPU runs are deterministic anyway).
        checkpoint_every: steps between checkpoints (``last``).
        keep_every: steps between checkpoints that are kept for good (0 keeps only recent ones).
        keep_last: how many recent checkpoints to keep besides the kept-for-good ones.
        log_every: steps between CSV log rows.
        val_every: steps between validations (0 disables).
        eval_map: also compute NOCS mAP during validation (needs ``priorpose.eval``).
        progress: show a tqdm progress bar (rank 0 only).
        find_unused_parameters: DDP option; needed when a loss toggle leaves a head unused.
        max_minutes: stop (with a checkpoint) once this call of ``fit`` has trained for this
            many wall-clock minutes, wherever the schedule is (0: no limit). A safety stop for
            a time budget: size ``steps`` to the budget so that the schedule ends in time.
        compile: wrap the model in ``torch.compile`` (inductor) for training; farthest point
            sampling stays eager. Costs a compile at start (about a minute on a CPU).
        init_from: weights to start from (fine-tuning): a run folder, checkpoint folder or
            ``.safetensors`` file of the same architecture. The optimizer and schedule start
            fresh; a resumed run takes its own checkpoint instead.
    """

    steps: int = 1000
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 100
    min_lr_ratio: float = 0.01
    grad_clip: float = 1.0
    amp: str = "bf16"
    seed: int = 0
    deterministic: bool = False
    checkpoint_every: int = 500
    keep_every: int = 0
    keep_last: int = 2
    log_every: int = 10
    val_every: int = 0
    eval_map: bool = False
    progress: bool = True
    find_unused_parameters: bool = True
    init_from: str | None = None
    compile: bool = False
    max_minutes: float = 0.0

    def __post_init__(self) -> None:
        if self.amp not in ("off", "bf16", "fp16"):
            raise ConfigError(
                f"train.amp {self.amp!r} is not valid. Valid: ['off', 'bf16', 'fp16']"
            )
        for name in ("steps", "batch_size", "checkpoint_every", "log_every"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)!r}")
        self.betas = tuple(float(b) for b in self.betas)  # YAML gives a list


@dataclass
class RunConfig:
    """A whole training run: the four sections. ``model`` and ``loss`` stay plain dicts here.

    Attributes:
        data: the data section.
        model: ``{"name": "priorpose.cpu-small", **ModelConfig overrides}`` (a registered
            model, :mod:`priorpose.models.registry`), or ``{"preset": "cpu-small", ...}``.
        loss: LossConfig fields.
        train: the optimisation section.
        name: the config's name (file stem), for run folders and logs.
    """

    data: DataConfig = field(default_factory=DataConfig)
    model: dict[str, Any] = field(default_factory=lambda: {"name": "priorpose.cpu-small"})
    loss: dict[str, Any] = field(default_factory=dict)
    train: TrainConfig = field(default_factory=TrainConfig)
    name: str = "custom"

    @classmethod
    def from_dict(cls, d: dict[str, Any], name: str = "custom") -> RunConfig:
        """Validate a nested dict (as read from YAML). Unknown keys raise ConfigError."""
        if not isinstance(d, dict):
            raise ConfigError(f"a training config must be a mapping, got {type(d).__name__}")
        unknown = sorted(set(d) - set(SECTIONS) - {"name"})
        if unknown:
            raise ConfigError(f"unknown config section(s) {unknown}. Valid: {list(SECTIONS)}")
        if isinstance(d.get("model"), str):  # `model: priorpose.cpu-small` names a model
            d = {**d, "model": {"name": d["model"]}}
        for key in ("model", "loss"):
            if not isinstance(d.get(key, {}), dict):
                raise ConfigError(f"config section {key!r} must be a mapping")
        model = copy.deepcopy(d.get("model") or {"name": "priorpose.cpu-small"})
        return cls(
            data=dataclass_from_dict(DataConfig, d.get("data") or {}, prefix="data"),
            model=model,
            loss=copy.deepcopy(d.get("loss") or {}),
            train=dataclass_from_dict(TrainConfig, d.get("train") or {}, prefix="train"),
            name=str(d.get("name", name)),
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able nested dict; ``RunConfig.from_dict(c.to_dict())`` gives ``c`` back."""
        return json.loads(json.dumps({
            "name": self.name,
            "data": dataclasses.asdict(self.data),
            "model": self.model,
            "loss": self.loss,
            "train": dataclasses.asdict(self.train),
        }))


def apply_overrides(d: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides to a nested dict (a copy is returned).

    The value is parsed as YAML (``1e-3`` float, ``false`` bool, ``[a, b]`` list).
    Keys are checked later by :meth:`RunConfig.from_dict`, so a typo still raises ConfigError.

    >>> apply_overrides({"train": {"lr": 1.0}}, ["train.lr=0.5", "model.variant=serial"])
    {'train': {'lr': 0.5}, 'model': {'variant': 'serial'}}
    """
    out = copy.deepcopy(d)
    for item in overrides:
        key, value = parse_assignment(item, "override", "key.sub=value")
        parts = [p for p in key.split(".") if p]
        if not parts:
            raise ConfigError(f"override {item!r} has an empty key")
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {item!r}: {p!r} is not a section")
            node = nxt
        node[parts[-1]] = value
    return out


def _config_dir():
    return resources.files("priorpose") / "configs" / "train"


def list_train_configs() -> list[str]:
    """Names of the training configs shipped with the package (``paper``, ``cpu-small``, ...)."""
    return sorted(p.name[:-5] for p in _config_dir().iterdir() if p.name.endswith(".yaml"))


def load_run_config(name_or_path: str | Path, overrides: list[str] | None = None) -> RunConfig:
    """Read a training config by packaged name (``cpu-small``) or path, then apply overrides.

    A path like ``configs/cpu-small.yaml`` that does not exist on disk is looked up by its stem
    among the packaged configs.

    Raises:
        UnknownNameError: neither a file nor a packaged config (the message lists them).
        ConfigError: malformed YAML, unknown keys, bad values.
    """
    path = Path(name_or_path)
    if path.is_file():
        text, name = path.read_text(), path.stem
    else:
        stem = path.name[:-5] if path.name.endswith(".yaml") else path.name
        candidate = _config_dir() / f"{stem}.yaml"
        if not candidate.is_file():
            raise UnknownNameError("training config", str(name_or_path), list_train_configs())
        text, name = candidate.read_text(), stem
    try:
        raw = load_yaml(text) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"training config {name_or_path}: invalid YAML ({e})") from None
    if overrides:
        raw = apply_overrides(raw, overrides)
    return RunConfig.from_dict(raw, name=name)
