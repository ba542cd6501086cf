"""Shape-consistency terms (paper Sec. 3.4): canonical space and camera space.

Both filter with ground truth (training only) and then pull the kept points onto the
reconstructed canonical instance ``P_model`` by a one-sided squared Chamfer distance.
"""

from __future__ import annotations

import torch

from priorpose.losses.chamfer import nearest_dist2, one_sided_chamfer

__all__ = ["canonical_consistency", "camera_consistency", "place_points"]


def place_points(points_nocs: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
                 scale: torch.Tensor) -> torch.Tensor:
    """``scale P R^T + t``: ``(B, M, 3)`` NOCS to camera frame, ``R`` ``(B, 3, 3)``, ``t``
    ``(B, 3)``, ``scale`` ``(B,)``."""
    return scale.view(-1, 1, 1) * points_nocs @ R.transpose(1, 2) + t.unsqueeze(1)


def canonical_consistency(nocs: torch.Tensor, model: torch.Tensor, model_gt: torch.Tensor,
                          tau_can: float = 0.05) -> torch.Tensor:
    """``L_can``: predicted NOCS within ``tau_can`` of the GT model, one-sided Chamfer to ``model``.

    Args:
        nocs: ``(B, N, 3)`` predicted NOCS of the observed points.
        model: ``(B, M, 3)`` reconstructed canonical instance (NOCS).
        model_gt: ``(B, P, 3)`` ground-truth canonical instance (NOCS).
        tau_can: threshold on the nearest distance to ``model_gt`` (NOCS units, not squared).
    """
    keep = nearest_dist2(nocs.detach(), model_gt) < tau_can**2
    return one_sided_chamfer(nocs, model, keep)


def camera_consistency(points: torch.Tensor, model: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
                       size: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor,
                       scale_gt: torch.Tensor, model_gt: torch.Tensor, tau_cam: float = 0.02,
                       normalize: bool = True) -> torch.Tensor:
    """``L_cam``: observations within ``tau_cam`` of the posed GT model, one-sided Chamfer to the
    reconstruction posed by the prediction, ``||s|| P_model R^T + t``.

    Args:
        points: ``(B, N, 3)`` observed points, camera frame (m).
        model: ``(B, M, 3)`` reconstructed canonical instance.
        R, t, size: predicted pose ``(B, 3, 3)``, ``(B, 3)`` m, ``(B, 3)`` m.
        R_gt, t_gt, scale_gt: ground truth ``(B, 3, 3)``, ``(B, 3)`` m, ``(B,)`` = ``||s_gt||``.
        model_gt: ``(B, P, 3)`` ground-truth canonical instance (NOCS).
        tau_cam: filter threshold (m).
        normalize: divide camera-frame coordinates by ``scale_gt`` before the Chamfer, so the
            value is in NOCS units squared, comparable across object sizes (off: m^2 as in the
            paper's formula).
    """
    keep = nearest_dist2(points, place_points(model_gt, R_gt, t_gt, scale_gt)) < tau_cam**2
    posed = place_points(model, R, t, size.norm(dim=-1))
    if normalize:
        k = scale_gt.clamp_min(1e-6).view(-1, 1, 1)
        return one_sided_chamfer(points / k, posed / k, keep)
    return one_sided_chamfer(points, posed, keep)
