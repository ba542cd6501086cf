"""The interfaces every pose backend, segmenter, classifier and refiner implements."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose
from priorpose.core.prior import CategoryPrior
from priorpose.observation import ObjectObservation, ObservationSpec

__all__ = ["ObservationBatch", "Backend", "Segmenter", "Classifier", "Refiner"]


@dataclass(frozen=True, eq=False)
class ObservationBatch:
    """The objects of one frame that have enough valid depth, ready for a backend.

    Attributes:
        frame: the frame they come from.
        detections: ``B`` detections, each with a category.
        observations: ``B`` extracted observations (points, crop, pixel indices).
        categories: ``B`` category names.
        priors: ``B`` category priors (the same object for objects of one category).
    """

    frame: RGBDFrame
    detections: list[Detection]
    observations: list[ObjectObservation]
    categories: list[str]
    priors: list[CategoryPrior]

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def points(self) -> np.ndarray:
        """``(B, N, 3)`` float32 observed points, camera frame, metres."""
        return np.stack([o.points for o in self.observations])

    @property
    def crops(self) -> np.ndarray:
        """``(B, S, S, 3)`` uint8 RGB crops."""
        return np.stack([o.crop for o in self.observations])

    @property
    def crop_index(self) -> np.ndarray:
        """``(B, N)`` int64 flattened crop pixel of each point."""
        return np.stack([o.crop_index for o in self.observations])

    def subset(self, keep: list[int]) -> ObservationBatch:
        """The batch restricted to items ``keep`` (in that order)."""
        return ObservationBatch(
            self.frame,
            [self.detections[i] for i in keep],
            [self.observations[i] for i in keep],
            [self.categories[i] for i in keep],
            [self.priors[i] for i in keep],
        )


class Backend(abc.ABC):
    """Estimates (R, t, s) for a batch of observed objects."""

    #: the registered name, for messages and reports
    name: str = "backend"

    @property
    def observation_spec(self) -> ObservationSpec | None:
        """The observation this backend must be fed (a learned backend: what its network was
        trained on), or None when it takes any (the estimator then uses its config's
        ``n_points``/``crop_size``/``outlier_factor``). The estimator reads it; it never
        declares sizes of its own for a backend that has a spec."""
        return None

    @abc.abstractmethod
    def estimate(self, batch: ObservationBatch) -> list[ObjectPose]:
        """One :class:`ObjectPose` per batch item, in order."""


class Segmenter(abc.ABC):
    """Proposes object masks in a frame (categories may be None)."""

    name: str = "segmenter"

    @abc.abstractmethod
    def segment(self, frame: RGBDFrame) -> list[Detection]:
        """Detections of the frame's objects."""


class Classifier(abc.ABC):
    """Decides the category of class-agnostic detections."""

    name: str = "classifier"

    @abc.abstractmethod
    def classify(self, batch: ObservationBatch) -> list[tuple[str, float]]:
        """``(category, score)`` per batch item (the batch's categories are placeholders)."""


class Refiner(abc.ABC):
    """Improves the poses of a batch; returns the input pose where it cannot improve it."""

    name: str = "refiner"

    @abc.abstractmethod
    def refine(self, batch: ObservationBatch, poses: list[ObjectPose]) -> list[ObjectPose]:
        """One refined pose per batch item, in order."""
