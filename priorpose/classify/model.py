"""A small category classifier: a PointNet on normalised points plus a tiny CNN on the crop."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from priorpose.core.prior import NOCS_CATEGORIES
from priorpose.errors import CheckpointError, ConfigError, ShapeError

__all__ = ["ClassifierConfig", "CategoryClassifier", "normalize_observation", "load_classifier"]


@dataclass(frozen=True)
class ClassifierConfig:
    """Architecture of :class:`CategoryClassifier`.

    Attributes:
        categories: output classes, in logit order.
        n_points: observed points per object used in training (any count works at inference).
        crop_size: the crop is resized to this side before the CNN (pixels).
        point_widths: widths of the shared point MLP (the last is the global feature).
        cnn_widths: channels of the stride-2 conv layers.
        hidden: width of the classification MLP.
    """

    categories: tuple[str, ...] = NOCS_CATEGORIES
    n_points: int = 256
    crop_size: int = 64
    point_widths: tuple[int, ...] = (64, 128, 256)
    cnn_widths: tuple[int, ...] = (16, 32, 64, 64)
    hidden: int = 128

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClassifierConfig:
        """From a JSON dict; unknown keys raise ConfigError listing the valid ones."""
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ConfigError(f"unknown classifier config key(s) {unknown}. Valid: {valid}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}


def normalize_observation(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centre ``(B, N, 3)`` camera points on their mean and divide by their max radius.

    Returns:
        ``(B, N, 3)`` normalised points and ``(B, 1)`` log radius (metres): the shape goes to
        the PointNet, the metric size is kept as one feature (a can and a laptop differ in it).
    """
    c = points.mean(1, keepdim=True)
    r = (points - c).norm(dim=-1).amax(1).clamp_min(1e-4)
    return (points - c) / r.view(-1, 1, 1), torch.log(r).unsqueeze(1)


class CategoryClassifier(nn.Module):
    """``(points (B,N,3) m, crop (B,3,S,S) in [0,1]) -> logits (B, C)``."""

    def __init__(self, cfg: ClassifierConfig):
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = []
        c_in = 3
        for w in cfg.point_widths:
            layers += [nn.Conv1d(c_in, w, 1), nn.BatchNorm1d(w), nn.ReLU()]
            c_in = w
        self.point_mlp = nn.Sequential(*layers)
        conv: list[nn.Module] = []
        c_in = 3
        for w in cfg.cnn_widths:
            conv += [nn.Conv2d(c_in, w, 3, stride=2, padding=1), nn.BatchNorm2d(w), nn.ReLU()]
            c_in = w
        self.cnn = nn.Sequential(*conv)
        feat = cfg.point_widths[-1] + cfg.cnn_widths[-1] + 1
        self.head = nn.Sequential(nn.Linear(feat, cfg.hidden), nn.ReLU(),
                                  nn.Linear(cfg.hidden, len(cfg.categories)))

    def forward(self, points: torch.Tensor, crop: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ShapeError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
        if crop.ndim != 4 or crop.shape[1] != 3 or crop.shape[0] != points.shape[0]:
            raise ShapeError(f"crop must have shape (B, 3, S, S), got {tuple(crop.shape)}")
        xyz, log_r = normalize_observation(points.float())
        g = self.point_mlp(xyz.transpose(1, 2)).amax(-1)
        s = self.cfg.crop_size
        img = crop.float()
        if img.shape[-1] != s or img.shape[-2] != s:
            img = F.interpolate(img, size=(s, s), mode="bilinear", antialias=True,
                                align_corners=False)
        im = self.cnn(img).mean((-2, -1))
        return self.head(torch.cat([g, im, log_r], dim=1))


KIND = "category-classifier"  # the checkpoint header's ``kind`` of a classifier file


def load_classifier(path: str | Path, device: str = "cpu") -> CategoryClassifier:
    """A classifier from a file written by :func:`train_classifier` (SHA-256 verified).

    Raises:
        CheckpointError: missing/corrupt file, not a classifier checkpoint, or mismatched
            architecture.
    """
    from priorpose.train.checkpoint import load_checkpoint, load_state_dict_into

    state, config = load_checkpoint(path, device=device)
    if config.get("kind") != KIND:
        raise CheckpointError(f"{path} is not a category-classifier checkpoint "
                              f"(kind {config.get('kind')!r})")
    model = CategoryClassifier(ClassifierConfig.from_dict(config["classifier"])).to(device)
    load_state_dict_into(model, state, source=str(path))
    return model.eval()
