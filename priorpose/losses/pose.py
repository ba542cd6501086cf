"""Symmetry-aware pose loss (paper Sec. 3.4, after PS6D).

Convention: ``sym`` per sample is 0 (no symmetry: the rotation term is ``||R_gt - R||_F``) or 1
(continuous symmetry about the canonical y axis: ``min over theta of ||R_gt R_y(theta) - R||_F``,
computed in closed form, so it is exact and invariant to any y rotation of ``R_gt``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from priorpose.errors import InvalidInputError

__all__ = ["PoseLoss", "symmetric_rotation_distance", "symmetric_rotation_distance_reference",
           "pose_loss"]


class PoseLoss(NamedTuple):
    """The three unweighted terms, batch means: rotation (Frobenius), translation (m), size (m)."""

    rotation: torch.Tensor
    translation: torch.Tensor
    size: torch.Tensor


def symmetric_rotation_distance(R: torch.Tensor, R_gt: torch.Tensor, sym: torch.Tensor,
                                eps: float = 1e-8) -> torch.Tensor:
    """``(B,)`` Frobenius distance to the nearest symmetric equivalent of ``R_gt``.

    With ``A = R_gt^T R``, ``||R_gt R_s - R||_F^2 = 6 - 2 tr(R_s^T A)`` for rotations; over
    ``R_s = R_y(theta)`` the trace is at most ``A_11 + sqrt((A_00 + A_22)^2 + (A_02 - A_20)^2)``.

    Args:
        R: ``(B, 3, 3)`` predicted rotations.
        R_gt: ``(B, 3, 3)`` ground truth.
        sym: ``(B,)`` int, 0 or 1.
    """
    if sym.numel() and (int(sym.min()) < 0 or int(sym.max()) > 1):
        raise InvalidInputError(f"sym must be 0 (none) or 1 (continuous about y), got {sym.tolist()}")
    A = R_gt.transpose(1, 2) @ R
    tr_none = A.diagonal(dim1=1, dim2=2).sum(-1)
    tr_y = A[:, 1, 1] + torch.sqrt((A[:, 0, 0] + A[:, 2, 2]) ** 2 + (A[:, 0, 2] - A[:, 2, 0]) ** 2
                                   + eps)
    tr = torch.where(sym.bool(), tr_y, tr_none)
    return torch.sqrt((6.0 - 2.0 * tr).clamp_min(0.0) + eps)


def symmetric_rotation_distance_reference(R: torch.Tensor, R_gt: torch.Tensor, sym: torch.Tensor,
                                          n_angles: int = 3600) -> torch.Tensor:
    """Brute force: the minimum over ``n_angles`` sampled y rotations (for ``sym == 1``)."""
    out = []
    a = torch.linspace(0, 2 * torch.pi, n_angles + 1, dtype=R.dtype)[:-1]
    c, s = torch.cos(a), torch.sin(a)
    Ry = torch.zeros(n_angles, 3, 3, dtype=R.dtype)
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1, -s, c
    for b in range(R.shape[0]):
        group = Ry if int(sym[b]) == 1 else torch.eye(3, dtype=R.dtype)[None]
        out.append(torch.linalg.matrix_norm(R_gt[b] @ group - R[b]).min())
    return torch.stack(out)


def pose_loss(R: torch.Tensor, t: torch.Tensor, s: torch.Tensor, R_gt: torch.Tensor,
              t_gt: torch.Tensor, s_gt: torch.Tensor, sym: torch.Tensor) -> PoseLoss:
    """Rotation term (symmetry-aware), ``||t - t_gt||_2`` and ``||s - s_gt||_2``, batch means.

    Args:
        R, R_gt: ``(B, 3, 3)``; t, t_gt: ``(B, 3)`` m; s, s_gt: ``(B, 3)`` m; sym: ``(B,)``.
    """
    return PoseLoss(
        symmetric_rotation_distance(R, R_gt, sym).mean(),
        (t - t_gt).norm(dim=-1).mean(),
        (s - s_gt).norm(dim=-1).mean(),
    )
