"""Batched weighted Umeyama similarity fit in torch (the numpy reference is
:func:`priorpose.geometry.umeyama`)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from priorpose.errors import ShapeError

__all__ = ["BatchedSimilarity", "umeyama_batched"]


class BatchedSimilarity(NamedTuple):
    """``dst = s * R @ src + t`` per batch item: ``R`` ``(B, 3, 3)``, ``t`` ``(B, 3)``, ``s`` ``(B,)``."""

    R: torch.Tensor
    t: torch.Tensor
    s: torch.Tensor


def umeyama_batched(src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None,
                    eps: float = 1e-9) -> BatchedSimilarity:
    """Least-squares similarity from ``src`` ``(B, N, 3)`` onto ``dst`` ``(B, N, 3)``.

    Args:
        src: e.g. predicted NOCS of the observed points.
        dst: e.g. the observed points, camera frame (m).
        weights: ``(B, N)`` non-negative (e.g. reliability); None weighs all points equally.

    Returns:
        The fit; ``s`` is the NOCS-to-metre scale ``||size||`` when ``src`` is NOCS.
    """
    if src.shape != dst.shape or src.ndim != 3 or src.shape[-1] != 3:
        raise ShapeError(f"src and dst must both be (B, N, 3), got {tuple(src.shape)}, "
                         f"{tuple(dst.shape)}")
    w = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device) if weights is None else weights
    w = w / (w.sum(-1, keepdim=True) + eps)
    mu_s = (w.unsqueeze(-1) * src).sum(1)
    mu_d = (w.unsqueeze(-1) * dst).sum(1)
    xs, xd = src - mu_s.unsqueeze(1), dst - mu_d.unsqueeze(1)
    cov = (xd * w.unsqueeze(-1)).transpose(1, 2) @ xs  # (B, 3, 3)
    U, S, Vh = torch.linalg.svd(cov)
    sign = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    d = torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], -1)
    R = U @ torch.diag_embed(d) @ Vh
    var_s = (w * (xs * xs).sum(-1)).sum(-1)
    s = (S * d).sum(-1) / (var_s + eps)
    t = mu_d - s.unsqueeze(-1) * (R @ mu_s.unsqueeze(-1)).squeeze(-1)
    return BatchedSimilarity(R, t, s)
