"""One call from a config to a trained run folder (what ``priorpose train`` does)."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from priorpose.train.build import build_datasets, build_loss, build_model, resolve_model_config
from priorpose.train.config import RunConfig
from priorpose.train.distributed import init_distributed, mix_seed
from priorpose.train.trainer import Trainer, TrainResult

__all__ = ["run_training"]


def run_training(
    config: RunConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    max_steps: int | None = None,
    device: str = "cpu",
) -> TrainResult:
    """Build model, loss and data from ``config`` and train into ``run_dir``.

    Under ``torchrun`` every process calls this; the process group is joined here (gloo on
    CPU, NCCL on CUDA) and left at the end.
    """
    if device.startswith("cuda") and not torch.cuda.is_available():
        from priorpose.errors import ConfigError

        raise ConfigError("--device cuda was asked for but torch sees no CUDA device")
    owns_group = not (torch.distributed.is_available() and torch.distributed.is_initialized())
    info = init_distributed(device)
    try:
        seed = config.train.seed
        random.seed(seed)
        np.random.seed(seed % 2**32)  # noqa: NPY002 - seeds third-party global draws
        torch.manual_seed(mix_seed(seed, 0xC0FFEE))  # same initial weights on every rank
        model, model_dict = build_model(config.model)
        from priorpose.models.registry import resolve_network_config

        model_name = resolve_network_config(config.model)[1]
        if config.train.init_from:
            from priorpose.train.checkpoint import load_checkpoint, load_state_dict_into

            state, _ = load_checkpoint(config.train.init_from)
            load_state_dict_into(model, state, source=f"train.init_from {config.train.init_from}")
        loss = build_loss(config.loss)
        train_set, val_set = build_datasets(config.data, resolve_model_config(config.model),
                                            seed)
        trainer = Trainer(model, loss, train_set, config, run_dir, val_set=val_set,
                          device=device, dist_info=info, model_config=model_dict,
                          model_name=model_name)
        return trainer.fit(resume=resume, max_steps=max_steps)
    finally:
        if owns_group and info.initialized and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
