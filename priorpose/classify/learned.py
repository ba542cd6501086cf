"""The ``learned`` classifier stage: a trained :class:`CategoryClassifier` behind ``Classifier``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from priorpose.backends.base import Classifier, ObservationBatch
from priorpose.classify.model import CategoryClassifier
from priorpose.errors import UnknownCategoryError

__all__ = ["LearnedClassifier"]


class LearnedClassifier(Classifier):
    """Classifies observed objects from their points and crop.

    Args:
        model: a trained classifier.
        device: torch device.
        allowed: categories it may answer (e.g. those with a prior); None allows all.
    """

    name = "learned"

    def __init__(self, model: CategoryClassifier, device: str = "cpu",
                 allowed: Sequence[str] | None = None):
        self.model = model.to(device).eval()
        self.device = device
        cats = list(model.cfg.categories)
        keep = cats if allowed is None else [c for c in cats if c in set(allowed)]
        if not keep:
            raise UnknownCategoryError("classifier category", list(allowed or []), cats)
        self.mask = torch.tensor([c in keep for c in cats], device=device)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu",
                        allowed: Sequence[str] | None = None) -> LearnedClassifier:
        from priorpose.classify.model import load_classifier

        return cls(load_classifier(path, device), device, allowed)

    @torch.no_grad()
    def scores(self, points: torch.Tensor, crops_uint8: torch.Tensor) -> torch.Tensor:
        """``(B, C)`` probabilities from ``points (B,N,3)`` m and ``crops (B,S,S,3)`` uint8."""
        crop = crops_uint8.to(self.device).permute(0, 3, 1, 2).float() / 255.0
        logits = self.model(points.to(self.device).float(), crop)
        return torch.softmax(logits.masked_fill(~self.mask, float("-inf")), dim=1)

    def classify(self, batch: ObservationBatch) -> list[tuple[str, float]]:
        if len(batch) == 0:
            return []
        p = self.scores(torch.from_numpy(batch.points), torch.from_numpy(batch.crops))
        best, idx = p.max(1)
        cats = self.model.cfg.categories
        return [(cats[i], float(s)) for i, s in zip(idx.tolist(), best.tolist())]
