"""Training objectives of PriorPose: NOCS, pose, reconstruction and shape consistency."""

from priorpose.losses.chamfer import chamfer_squared, nearest_dist2, one_sided_chamfer
from priorpose.losses.consistency import camera_consistency, canonical_consistency, place_points
from priorpose.losses.nocs import NocsLoss, nocs_loss
from priorpose.losses.pose import PoseLoss, pose_loss, symmetric_rotation_distance
from priorpose.losses.total import LOSS_KEYS, LossConfig, PriorPoseLoss

__all__ = [
    "LOSS_KEYS",
    "LossConfig",
    "NocsLoss",
    "PoseLoss",
    "PriorPoseLoss",
    "camera_consistency",
    "canonical_consistency",
    "chamfer_squared",
    "nearest_dist2",
    "nocs_loss",
    "one_sided_chamfer",
    "place_points",
    "pose_loss",
    "symmetric_rotation_distance",
]
