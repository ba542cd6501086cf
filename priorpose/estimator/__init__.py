"""The PoseEstimator API and its configuration."""

from typing import Any

from priorpose.estimator.config import (
    ComponentConfig,
    EstimatorConfig,
    available_presets,
    load_config,
)
from priorpose.estimator.estimator import PoseEstimator

__all__ = ["ComponentConfig", "EstimatorConfig", "PoseEstimator", "available_presets",
           "load_config"]

_TRACKING = ("PoseTracker", "Track", "TrackedObject", "TrackerConfig")


def __getattr__(name: str) -> Any:
    """``priorpose.estimator.PoseTracker`` and its companions, kept for code written before
    they moved to :mod:`priorpose.tracking` (imported lazily: that package builds on this
    one)."""
    if name in _TRACKING:
        import priorpose.tracking

        return getattr(priorpose.tracking, name)
    raise AttributeError(f"module 'priorpose.estimator' has no attribute {name!r}")
