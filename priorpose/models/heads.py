"""Prediction heads (paper Sec. 3.3): NOCS + reliability, deformation, deep pose regressor."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["rotation_6d_to_matrix", "NocsHead", "DeformationHead", "PoseRegressor"]


def rotation_6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """Continuous 6D rotation (Zhou et al., 2019) ``(B, 6)`` -> ``(B, 3, 3)`` by Gram-Schmidt.

    The two 3-vectors become the first two **columns** of R.

    >>> R = rotation_6d_to_matrix(torch.tensor([[1., 0, 0, 0, 1, 0]]))
    >>> torch.allclose(R, torch.eye(3)[None])
    True
    """
    a, b = x[..., :3], x[..., 3:]
    c0 = F.normalize(a, dim=-1)
    c1 = F.normalize(b - (c0 * b).sum(-1, keepdim=True) * c0, dim=-1)
    c2 = torch.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], -1)


def _mlp(a: int, h: int, b: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(a, h), nn.ReLU(inplace=True), nn.Linear(h, h),
                         nn.ReLU(inplace=True), nn.Linear(h, b))


class NocsHead(nn.Module):
    """``F_obs`` ``(B, N, D)`` -> NOCS ``(B, N, 3)`` and reliability ``r`` ``(B, N)`` in [0, 1]."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = _mlp(dim, dim // 2, 4)

    def forward(self, f_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.mlp(f_obs)
        return out[..., :3], torch.sigmoid(out[..., 3])


class DeformationHead(nn.Module):
    """``F_prior`` ``(B, M, D)`` -> displacements ``Delta`` ``(B, M, 3)`` (NOCS units)."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = _mlp(dim, dim // 2, 3)

    def forward(self, f_prior: torch.Tensor) -> torch.Tensor:
        return self.mlp(f_prior)


class PoseRegressor(nn.Module):
    """Deep pose estimator from ``f_pose = [P_nocs || P_obs || F_obs]``.

    A shared per-point MLP, max- and mean-pooled, then three MLPs predict the 6D rotation, the
    translation and the size in the normalized observation frame (see ``PriorPoseNet``).

    Args:
        dim: ``D`` of ``F_obs``.
        hidden: width of the per-point MLP and the heads.
    """

    def __init__(self, dim: int, hidden: int = 256):
        super().__init__()
        self.point = nn.Sequential(nn.Linear(dim + 6, hidden), nn.ReLU(inplace=True),
                                   nn.Linear(hidden, hidden), nn.ReLU(inplace=True))
        self.rot, self.trans, self.size = (_mlp(2 * hidden, hidden, n) for n in (6, 3, 3))

    def forward(self, nocs: torch.Tensor, xyz: torch.Tensor, f_obs: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(B, N, 3)`` NOCS, ``(B, N, 3)`` normalized points, ``(B, N, D)`` ->
        ``R`` ``(B, 3, 3)``, ``t_n`` ``(B, 3)``, ``s_n`` ``(B, 3)`` (positive)."""
        h = self.point(torch.cat([nocs, xyz, f_obs], -1))
        g = torch.cat([h.amax(1), h.mean(1)], -1)
        R = rotation_6d_to_matrix(self.rot(g) + g.new_tensor([1.0, 0, 0, 0, 1, 0]))
        return R, self.trans(g), F.softplus(self.size(g)) + 1e-4
