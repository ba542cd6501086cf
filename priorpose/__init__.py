"""priorpose: category-level object pose estimation with a plugin API.

>>> import priorpose
>>> est = priorpose.PoseEstimator.from_config()          # doctest: +SKIP
>>> poses = est.predict(frame, detections)                # doctest: +SKIP
>>> tracker = priorpose.PoseTracker(est)                  # doctest: +SKIP
>>> objects = tracker.update(frame)  # per frame of a sequence  # doctest: +SKIP
"""

from priorpose.core import (
    NOCS_CATEGORIES,
    CameraIntrinsics,
    CategoryPrior,
    Detection,
    ObjectPose,
    PoseStatus,
    RGBDFrame,
    Symmetry,
)
from priorpose.errors import (
    CheckpointError,
    ConfigError,
    DatasetError,
    InvalidInputError,
    PluginError,
    PriorPoseError,
    ShapeError,
    TrackingError,
    UnknownBackendError,
    UnknownCategoryError,
)
from priorpose.estimator import (
    EstimatorConfig,
    PoseEstimator,
    available_presets,
)
from priorpose.plugin import hookimpl
from priorpose.tracking import PoseTracker, TrackedObject, TrackerConfig

__version__ = "0.1.0"

__all__ = [
    "NOCS_CATEGORIES",
    "CameraIntrinsics",
    "CategoryPrior",
    "CheckpointError",
    "ConfigError",
    "DatasetError",
    "Detection",
    "EstimatorConfig",
    "InvalidInputError",
    "ObjectPose",
    "PluginError",
    "PoseEstimator",
    "PoseStatus",
    "PoseTracker",
    "PriorPoseError",
    "RGBDFrame",
    "ShapeError",
    "Symmetry",
    "TrackedObject",
    "TrackerConfig",
    "TrackingError",
    "UnknownBackendError",
    "UnknownCategoryError",
    "available_backends",
    "available_presets",
    "hookimpl",
    "__version__",
]


def available_backends() -> list[str]:
    """Names of the registered pose backends (built-in and from plugins)."""
    from priorpose.plugin import get_components

    return get_components().backends.names()
