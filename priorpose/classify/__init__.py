"""The category classifier stage (class-agnostic detections -> category + score)."""

from __future__ import annotations

from typing import Any

from priorpose.classify.learned import LearnedClassifier
from priorpose.classify.model import CategoryClassifier, ClassifierConfig, load_classifier

# training names resolve lazily: inference must not import the training loop
_TRAINING = ("ClassifierReport", "evaluate_classifier", "train_classifier")

__all__ = [
    "CategoryClassifier",
    "ClassifierConfig",
    "ClassifierReport",
    "LearnedClassifier",
    "evaluate_classifier",
    "load_classifier",
    "train_classifier",
]


def __getattr__(name: str) -> Any:
    if name in _TRAINING:
        from priorpose.classify import train

        return getattr(train, name)
    raise AttributeError(f"module 'priorpose.classify' has no attribute {name!r}")
