"""The public value types: camera, frame, detection, prior, pose."""

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.prior import (
    NOCS_CATEGORIES,
    CategoryPrior,
    Symmetry,
    default_symmetry,
    load_default_priors,
)

__all__ = [
    "CameraIntrinsics",
    "Detection",
    "RGBDFrame",
    "ObjectPose",
    "PoseStatus",
    "NOCS_CATEGORIES",
    "CategoryPrior",
    "Symmetry",
    "default_symmetry",
    "load_default_priors",
]
