"""Reliability-weighted NOCS regression with a self-calibrated reliability (paper Sec. 3.4)."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

__all__ = ["NocsLoss", "nocs_loss"]


class NocsLoss(NamedTuple):
    """``nocs``: the weighted regression term; ``reliability``: the calibration term of ``r``."""

    nocs: torch.Tensor
    reliability: torch.Tensor


def nocs_loss(pred: torch.Tensor, target: torch.Tensor, reliability: torch.Tensor,
              beta: float = 0.1, tau: float = 0.05, eps: float = 1e-6) -> NocsLoss:
    """``L_nocs = sum_i w_i e_i / (sum_i w_i + eps)`` and the reliability calibration.

    ``e_i`` is the Smooth-L1 error (``beta``, NOCS units) averaged over the three coordinates,
    ``w_i = sg(r_i) / (mean_j sg(r_j) + eps)``. The reliability is trained towards
    ``r*_i = exp(-sg(e_i) / tau)`` by binary cross-entropy (the paper defers its calibration to
    the supplementary; this is our choice, see docs/method.md).

    Args:
        pred: ``(B, N, 3)`` predicted NOCS.
        target: ``(B, N, 3)`` ground-truth NOCS.
        reliability: ``(B, N)`` predicted ``r`` in [0, 1].

    Returns:
        Both terms, averaged over the batch.
    """
    e = F.smooth_l1_loss(pred, target, reduction="none", beta=beta).mean(-1)  # (B, N)
    r = reliability.detach()
    w = r / (r.mean(-1, keepdim=True) + eps)
    l_nocs = ((w * e).sum(-1) / (w.sum(-1) + eps)).mean()
    r_target = torch.exp(-e.detach() / tau)
    l_rel = F.binary_cross_entropy(reliability.clamp(eps, 1 - eps), r_target)
    return NocsLoss(l_nocs, l_rel)
