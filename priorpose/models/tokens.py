"""Token embeddings of the two streams (paper Sec. 3.1).

Observation tokens ``T_obs = Proj([F_geo || F_img || F_pos])`` from PointNet++ features, image
features sampled at each point's crop pixel, and an MLP of the coordinates. Prior tokens
``T_prior = Proj([E_learn || E_geo])`` from a learnable embedding per prior point (one table
per category) and an MLP of the prior coordinates.
"""

from __future__ import annotations

import torch
from torch import nn

from priorpose.errors import InvalidInputError
from priorpose.models.image_encoders import ImageEncoder, sample_point_features
from priorpose.models.pointnet2 import GeometryRouting, PointNet2Encoder

__all__ = ["coordinate_mlp", "ObservationTokenizer", "PriorTokenizer"]


def _tracing() -> bool:
    """True while ``torch.jit.trace`` or ``torch.export`` (the ONNX exporter) records the graph."""
    return torch.jit.is_tracing() or torch.compiler.is_exporting()


def coordinate_mlp(out_channels: int, hidden: int = 64) -> nn.Sequential:
    """``(..., 3) -> (..., out_channels)`` positional MLP."""
    return nn.Sequential(nn.Linear(3, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_channels))


class ObservationTokenizer(nn.Module):
    """Observed points + crop -> tokens ``(B, N, D)``.

    Args:
        dim: ``D``.
        geometry: the PointNet++ encoder (``D_g`` channels).
        image: the image encoder (``D_i`` channels).
        pos_channels: ``D_p``.
    """

    def __init__(self, dim: int, geometry: PointNet2Encoder, image: ImageEncoder, pos_channels: int):
        super().__init__()
        self.geometry, self.image = geometry, image
        self.pos = coordinate_mlp(pos_channels)
        self.proj = nn.Linear(geometry.out_channels + image.out_channels + pos_channels, dim)

    def forward(self, xyz: torch.Tensor, crop: torch.Tensor, crop_index: torch.Tensor,
                routing: GeometryRouting | None = None) -> torch.Tensor:
        """``xyz`` ``(B, N, 3)`` normalized points, ``crop`` ``(B, 3, S, S)`` in [0, 1],
        ``crop_index`` ``(B, N)``, ``routing`` of ``xyz`` (None: computed) -> ``(B, N, D)``."""
        f_geo = self.geometry(xyz, routing)
        f_img = sample_point_features(self.image(crop), crop_index, crop.shape[-1])
        return self.proj(torch.cat([f_geo, f_img, self.pos(xyz)], -1))


class PriorTokenizer(nn.Module):
    """Prior points (NOCS) + category -> tokens ``(B, M, D)``.

    Args:
        dim: ``D``.
        n_prior: ``M``, the number of learnable embeddings per category.
        n_categories: number of embedding tables (1 shares one table across categories).
    """

    def __init__(self, dim: int, n_prior: int, n_categories: int):
        super().__init__()
        self.n_prior, self.n_categories = n_prior, n_categories
        self.learn = nn.Parameter(torch.randn(n_categories, n_prior, dim) * 0.02)
        self.geo = coordinate_mlp(dim)
        self.proj = nn.Linear(2 * dim, dim)

    def forward(self, prior: torch.Tensor, category_id: torch.Tensor) -> torch.Tensor:
        """``prior`` ``(B, M, 3)`` NOCS, ``category_id`` ``(B,)`` int64 -> ``(B, M, D)``."""
        if prior.shape[1] != self.n_prior:
            raise InvalidInputError(f"the model was built for {self.n_prior} prior points, "
                                    f"got {prior.shape[1]}")
        cid = category_id.long() if self.n_categories > 1 else torch.zeros_like(category_id).long()
        # the range check reads values, which a recorded graph cannot branch on: skipped while
        # tracing or exporting (OnnxRuntimeNetwork checks the ids before it runs the graph)
        if not _tracing() and cid.numel() and (int(cid.min()) < 0
                                               or int(cid.max()) >= self.n_categories):
            raise InvalidInputError(f"category_id must be in [0, {self.n_categories}), "
                                    f"got {cid.tolist()}")
        # a one-hot product, not ``self.learn[cid]``: the backward of advanced indexing
        # accumulates rows in a thread-dependent order on CPU (2-thread training was not
        # reproducible); the product gives the same values and a deterministic gradient
        onehot = torch.nn.functional.one_hot(cid, self.n_categories).to(self.learn.dtype)
        learn = torch.einsum("bc,cmd->bmd", onehot, self.learn)
        return self.proj(torch.cat([learn, self.geo(prior)], -1))
