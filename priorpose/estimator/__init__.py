"""The PoseEstimator API and its configuration."""

from priorpose.estimator.config import (
    ComponentConfig,
    EstimatorConfig,
    available_presets,
    load_config,
)
from priorpose.estimator.estimator import PoseEstimator
from priorpose.estimator.tracker import PoseTracker, Track, TrackedObject, TrackerConfig

__all__ = ["ComponentConfig", "EstimatorConfig", "PoseEstimator", "PoseTracker", "Track",
           "TrackedObject", "TrackerConfig", "available_presets", "load_config"]
