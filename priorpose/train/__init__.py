"""Training PriorPose networks: configs, the training loop, checkpoints.

``priorpose train --config cpu-small`` runs :func:`~priorpose.train.run.run_training`; see
``docs/training.md``.
"""

from __future__ import annotations

import importlib
from typing import Any

# Names resolve lazily (PEP 562): inference reads weights through ``priorpose.train.checkpoint``
# and must not pull in the training loop (``trainer``, DDP, the data pipeline) to do so.
_SOURCES = {
    "export_inference": "checkpoint", "find_last_checkpoint": "checkpoint",
    "load_checkpoint": "checkpoint", "load_state_dict_into": "checkpoint",
    "save_training_checkpoint": "checkpoint", "save_weights": "checkpoint",
    "DataConfig": "config", "RunConfig": "config", "TrainConfig": "config",
    "apply_overrides": "config", "list_train_configs": "config", "load_run_config": "config",
    "Trainer": "trainer", "TrainResult": "trainer",
}


def __getattr__(name: str) -> Any:
    if name in _SOURCES:
        value = getattr(importlib.import_module(f"priorpose.train.{_SOURCES[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'priorpose.train' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_SOURCES])


__all__ = [
    "DataConfig",
    "RunConfig",
    "TrainConfig",
    "TrainResult",
    "Trainer",
    "apply_overrides",
    "export_inference",
    "find_last_checkpoint",
    "list_train_configs",
    "load_checkpoint",
    "load_run_config",
    "load_state_dict_into",
    "save_training_checkpoint",
    "save_weights",
]
