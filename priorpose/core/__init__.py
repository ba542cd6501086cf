"""The public value types and rules: camera, frame, detection, prior, pose, reconstruction,
pose error, symmetry."""

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.pose_error import PoseError, pose_error
from priorpose.core.prior import NOCS_CATEGORIES, CategoryPrior, load_default_priors
from priorpose.core.reconstruction import Reconstruction
from priorpose.core.symmetry import SYMMETRIC_CATEGORIES, Symmetry, default_symmetry, is_y_symmetric

__all__ = [
    "CameraIntrinsics",
    "Detection",
    "RGBDFrame",
    "ObjectPose",
    "PoseStatus",
    "Reconstruction",
    "PoseError",
    "pose_error",
    "NOCS_CATEGORIES",
    "CategoryPrior",
    "SYMMETRIC_CATEGORIES",
    "Symmetry",
    "default_symmetry",
    "is_y_symmetric",
    "load_default_priors",
]
