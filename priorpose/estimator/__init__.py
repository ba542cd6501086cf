"""The PoseEstimator API and its configuration."""

from priorpose.estimator.config import (
    ComponentConfig,
    EstimatorConfig,
    available_presets,
    load_config,
)
from priorpose.estimator.estimator import PoseEstimator

__all__ = ["ComponentConfig", "EstimatorConfig", "PoseEstimator", "available_presets", "load_config"]
