"""Image encoders: a ``(B, 3, S, S)`` crop in [0, 1] to a feature map ``(B, C, h, w)``.

One registry: the plugin registry's ``image_encoders``
(:attr:`~priorpose.plugin.Components.image_encoders`), filled through the hook
``priorpose_register_image_encoders``. The network, training and the backends all build an
encoder with :func:`build_image_encoder`, so an encoder a plugin registers both trains and runs.
Two built-ins register through the very same hook:

* ``cnn`` (default): a compact strided CNN trained from scratch; CPU-friendly.
* ``dinov2``: ``transformers.Dinov2Model`` loaded from a local folder (``weights=PATH``), frozen
  by default, its patch tokens reshaped into a map. Needs ``pip install priorpose[dinov2]``.

:func:`sample_point_features` then reads the map at each observed point's crop pixel.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from priorpose.errors import ConfigError, PluginError, ShapeError

__all__ = [
    "ImageEncoder",
    "CompactCNN",
    "Dinov2Encoder",
    "build_image_encoder",
    "sample_point_features",
    "register_builtin_image_encoders",
]


class ImageEncoder(nn.Module):
    """Base class: ``forward(crop (B, 3, S, S) in [0, 1]) -> (B, out_channels, h, w)``.

    The map covers the whole crop (pixel centres of the map are evenly spread over it), which is
    what :func:`sample_point_features` assumes.
    """

    out_channels: int = 0


class CompactCNN(ImageEncoder):
    """Strided conv stack with GroupNorm: stride 8 output (``h = ceil(S / 8)``).

    Args:
        out_channels: ``C`` of the map.
        width: channels of the first stage (doubled at each of the next two).
    """

    def __init__(self, out_channels: int = 64, width: int = 32):
        super().__init__()

        def block(a: int, b: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(a, b, 3, stride, 1, bias=False), nn.GroupNorm(8 if b % 8 == 0 else 1, b),
                    nn.ReLU(inplace=True)]

        w = width
        self.net = nn.Sequential(
            *block(3, w, 2), *block(w, w, 1),
            *block(w, 2 * w, 2), *block(2 * w, 2 * w, 1),
            *block(2 * w, 4 * w, 2), nn.Conv2d(4 * w, out_channels, 1),
        )
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1),
                             persistent=False)
        self.out_channels = out_channels

    def forward(self, crop: torch.Tensor) -> torch.Tensor:
        """``(B, 3, S, S)`` in [0, 1] -> ``(B, C, ceil(S/8), ceil(S/8))``."""
        return self.net((crop - self.mean) / self.std)


class Dinov2Encoder(ImageEncoder):
    """DINOv2 patch features from ``transformers`` (imported lazily).

    Args:
        weights: a local folder with ``config.json`` and weights (``save_pretrained`` layout);
            nothing is downloaded.
        config: instead of ``weights``, a ``Dinov2Config`` keyword dict for a randomly
            initialized model (tests, or weights loaded later from a checkpoint).
        freeze: keep the backbone's weights fixed (the paper uses DINOv2 as a frozen extractor).
        image_size: resize crops to this side first (a multiple of the patch size); None keeps
            ``S`` rounded down to a multiple of the patch size.
    """

    def __init__(self, weights: str | Path | None = None, config: dict[str, Any] | None = None,
                 freeze: bool = True, image_size: int | None = None):
        super().__init__()
        try:
            import transformers
        except ImportError as e:
            raise ConfigError(
                "image encoder 'dinov2' needs the transformers package: "
                "pip install priorpose[dinov2]"
            ) from e
        if (weights is None) == (config is None):
            raise ConfigError("image encoder 'dinov2' needs exactly one of weights=PATH (a local "
                              "folder) or config={...} (random init)")
        if weights is not None:
            path = Path(weights)
            if not (path / "config.json").is_file():
                raise ConfigError(f"dinov2 weights folder {path} has no config.json")
            self.backbone = transformers.Dinov2Model.from_pretrained(str(path), local_files_only=True)
        else:
            self.backbone = transformers.Dinov2Model(transformers.Dinov2Config(**(config or {})))
        self.freeze = freeze
        if freeze:
            self.backbone.requires_grad_(False)
            self.backbone.eval()
        self.patch = int(self.backbone.config.patch_size)
        self.image_size = image_size
        self.out_channels = int(self.backbone.config.hidden_size)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1),
                             persistent=False)

    def train(self, mode: bool = True) -> Dinov2Encoder:
        super().train(mode)
        if self.freeze:
            self.backbone.eval()
        return self

    def forward(self, crop: torch.Tensor) -> torch.Tensor:
        """``(B, 3, S, S)`` in [0, 1] -> ``(B, hidden, S'/p, S'/p)``."""
        side = self.image_size or max(self.patch, crop.shape[-1] // self.patch * self.patch)
        x = (crop - self.mean) / self.std
        if x.shape[-1] != side:
            x = F.interpolate(x, size=(side, side), mode="bilinear", align_corners=False)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.freeze):
            tokens = self.backbone(pixel_values=x).last_hidden_state[:, 1:]  # drop CLS
        h = side // self.patch
        return tokens.transpose(1, 2).reshape(x.shape[0], -1, h, h)


#: the built-ins: name -> (class, description)
_BUILTINS: dict[str, tuple[type[ImageEncoder], str]] = {
    "cnn": (CompactCNN, "compact strided CNN trained from scratch (CPU-friendly, default)"),
    "dinov2": (Dinov2Encoder,
               "DINOv2 patch features via transformers, from a local folder (weights=PATH)"),
}


def build_image_encoder(name: str, params: dict[str, Any] | None = None,
                        context: Any = None) -> ImageEncoder:
    """Build a registered image encoder (a built-in or a plugin's) by name.

    Args:
        name: a name in the plugin registry's ``image_encoders`` (``priorpose backends``).
        params: its keyword parameters.
        context: the :class:`~priorpose.plugin.BuildContext` given to its factory (an empty
            one when None: training has no estimator context).

    Raises:
        UnknownNameError: no such encoder (the message lists the registered ones).
        ConfigError: an unknown parameter (the message lists the valid ones).
        PluginError: the plugin's factory failed.
    """
    from priorpose.plugin import BuildContext, get_components

    encoder = get_components().image_encoders.build(name, params, context or BuildContext())
    if not isinstance(encoder, nn.Module):
        raise PluginError(f"image encoder {name!r} built a {type(encoder).__name__}, not a "
                          "torch.nn.Module")
    return encoder


def sample_point_features(feature_map: torch.Tensor, crop_index: torch.Tensor,
                          crop_size: int, mode: str = "bilinear") -> torch.Tensor:
    """Features at each point's crop pixel.

    Args:
        feature_map: ``(B, C, h, w)`` covering the whole ``S x S`` crop.
        crop_index: ``(B, N)`` int64 flattened ``row * S + col`` in the crop.
        crop_size: ``S``.
        mode: ``"bilinear"`` or ``"nearest"`` (``grid_sample`` modes).

    Returns:
        ``(B, N, C)``; pixel centres map to ``((col + 0.5) / S, (row + 0.5) / S)`` of the map,
        so a map with ``h = w = S`` returns exactly its pixel values.
    """
    if feature_map.ndim != 4 or crop_index.ndim != 2 or crop_index.shape[0] != feature_map.shape[0]:
        raise ShapeError(f"need feature_map (B, C, h, w) and crop_index (B, N), got "
                         f"{tuple(feature_map.shape)} and {tuple(crop_index.shape)}")
    row = torch.div(crop_index, crop_size, rounding_mode="floor").to(feature_map.dtype)
    col = (crop_index % crop_size).to(feature_map.dtype)
    grid = torch.stack([(col + 0.5) / crop_size * 2 - 1, (row + 0.5) / crop_size * 2 - 1], -1)
    out = F.grid_sample(feature_map, grid.unsqueeze(1), mode=mode, padding_mode="border",
                        align_corners=False)  # (B, C, 1, N)
    return out[:, :, 0].transpose(1, 2)


def _factory_for(name: str) -> Callable[..., ImageEncoder]:
    builder = _BUILTINS[name][0]

    def factory(context: Any, **params: Any) -> ImageEncoder:
        return builder(**params)

    sig = inspect.signature(builder)
    ctx = inspect.Parameter("context", inspect.Parameter.POSITIONAL_OR_KEYWORD)
    kw = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for n, p in sig.parameters.items()
          if n != "self"]
    factory.__signature__ = sig.replace(parameters=[ctx, *kw])  # type: ignore[attr-defined]
    factory.__name__ = f"{name}_image_encoder"
    return factory


def register_builtin_image_encoders(registry: Any) -> None:
    """Register ``cnn`` and ``dinov2`` with ``registry.register(name, factory, description=...)``.

    Each ``factory(context, **params)`` ignores the context and exposes the encoder's keyword
    arguments in its signature, so the registry can name them in errors.
    """
    for name, (_, description) in _BUILTINS.items():
        registry.register(name, _factory_for(name), description=description)
