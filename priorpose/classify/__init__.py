"""The category classifier stage (class-agnostic detections -> category + score)."""

from priorpose.classify.learned import LearnedClassifier
from priorpose.classify.model import CategoryClassifier, ClassifierConfig
from priorpose.classify.train import (
    ClassifierReport,
    evaluate_classifier,
    load_classifier,
    train_classifier,
)

__all__ = [
    "CategoryClassifier",
    "ClassifierConfig",
    "ClassifierReport",
    "LearnedClassifier",
    "evaluate_classifier",
    "load_classifier",
    "train_classifier",
]
