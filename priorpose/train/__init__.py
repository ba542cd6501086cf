"""Training PriorPose networks: configs, the training loop, checkpoints.

``priorpose train --config cpu-small`` runs :func:`~priorpose.train.run.run_training`; see
``docs/training.md``.
"""

from priorpose.train.checkpoint import (
    export_inference,
    find_last_checkpoint,
    load_checkpoint,
    load_state_dict_into,
    save_training_checkpoint,
    save_weights,
)
from priorpose.train.config import (
    DataConfig,
    RunConfig,
    TrainConfig,
    apply_overrides,
    list_train_configs,
    load_run_config,
)
from priorpose.train.trainer import Trainer, TrainResult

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
