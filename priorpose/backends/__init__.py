"""Pose backends: the interface, and the built-in neural backends."""

from priorpose.backends.base import Backend, Classifier, ObservationBatch, Refiner, Segmenter

__all__ = ["Backend", "Classifier", "ObservationBatch", "Refiner", "Segmenter"]
