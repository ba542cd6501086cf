"""PointNet++ (Qi et al., 2017): multi-scale set abstraction and feature propagation.

Gives per-point geometric features ``F_geo`` ``(B, N, D_g)`` of the observed cloud. Built on the
pure-torch ops of :mod:`priorpose.models.ops` (no compiled kernels).

Convention: the input cloud is expected normalized (centred, divided by the object's robust
radius, see :class:`~priorpose.models.priorpose_net.PriorPoseNet`), so the ball radii are in
units of the object radius.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from priorpose.errors import ConfigError
from priorpose.models.ops import ball_query, farthest_point_sampling, gather_points, three_nn_interpolate

__all__ = ["SetAbstraction", "FeaturePropagation", "PointNet2Encoder"]


def _mlp(widths: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Multi-scale grouping: FPS centres, ball groups per radius, shared MLP, max-pool.

    Args:
        npoint: number of centres ``S`` (clamped to the cloud size).
        radii: one ball radius per scale.
        nsamples: points per ball, one per scale.
        in_channels: feature channels ``C`` of the input points (0 for xyz only).
        mlp: hidden/out widths of the shared MLP (the same for every scale).
    """

    def __init__(self, npoint: int, radii: Sequence[float], nsamples: Sequence[int],
                 in_channels: int, mlp: Sequence[int]):
        super().__init__()
        if len(radii) != len(nsamples) or not radii:
            raise ConfigError(f"radii {list(radii)} and nsamples {list(nsamples)} must pair up")
        self.npoint, self.radii, self.nsamples = npoint, list(radii), list(nsamples)
        self.mlps = nn.ModuleList(_mlp([in_channels + 3, *mlp]) for _ in radii)
        self.out_channels = mlp[-1] * len(radii)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``xyz`` ``(B, N, 3)``, ``feats`` ``(B, N, C)`` or None -> centres ``(B, S, 3)``,
        features ``(B, S, out_channels)``."""
        S = min(self.npoint, xyz.shape[1])
        centres = gather_points(xyz, farthest_point_sampling(xyz, S))
        outs = []
        for r, ns, mlp in zip(self.radii, self.nsamples, self.mlps):
            idx = ball_query(centres, xyz, r, ns)  # (B, S, ns)
            local = (gather_points(xyz, idx) - centres.unsqueeze(2)) / r
            if feats is not None:
                local = torch.cat([local, gather_points(feats, idx)], -1)
            outs.append(mlp(local).amax(2))
        return centres, torch.cat(outs, -1)


class FeaturePropagation(nn.Module):
    """Interpolates coarse features to a finer level (3-NN) and fuses them with its skip features.

    Args:
        in_channels: coarse channels + skip channels.
        mlp: widths of the fusing MLP.
    """

    def __init__(self, in_channels: int, mlp: Sequence[int]):
        super().__init__()
        self.mlp = _mlp([in_channels, *mlp])
        self.out_channels = mlp[-1]

    def forward(self, xyz_fine: torch.Tensor, xyz_coarse: torch.Tensor,
                feats_fine: torch.Tensor | None, feats_coarse: torch.Tensor) -> torch.Tensor:
        """``(B, n, 3)``, ``(B, m, 3)``, ``(B, n, C1)`` | None, ``(B, m, C2)`` -> ``(B, n, out)``."""
        up = three_nn_interpolate(xyz_fine, xyz_coarse, feats_coarse)
        if feats_fine is not None:
            up = torch.cat([up, feats_fine], -1)
        return self.mlp(up)


class PointNet2Encoder(nn.Module):
    """Two multi-scale set-abstraction levels and two propagation levels back to every point.

    Args:
        out_channels: ``D_g``.
        npoints: centres of the two abstraction levels.
        radii: ball radii per level (normalized units, see the module convention).
        nsamples: ball sizes per level.
        width: base width ``c``; the MLPs are ``[c, 2c]``, ``[2c, 4c]``, ``[4c, 2c]``, ``[2c, D_g]``.
    """

    def __init__(self, out_channels: int = 128, npoints: Sequence[int] = (256, 64),
                 radii: Sequence[Sequence[float]] = ((0.2, 0.4), (0.4, 0.8)),
                 nsamples: Sequence[Sequence[int]] = ((16, 32), (16, 32)), width: int = 32):
        super().__init__()
        if not (len(npoints) == len(radii) == len(nsamples) == 2):
            raise ConfigError("PointNet2Encoder needs exactly two levels of npoints/radii/nsamples")
        c = width
        self.sa1 = SetAbstraction(npoints[0], radii[0], nsamples[0], 0, [c, 2 * c])
        self.sa2 = SetAbstraction(npoints[1], radii[1], nsamples[1], self.sa1.out_channels,
                                  [2 * c, 4 * c])
        self.fp2 = FeaturePropagation(self.sa2.out_channels + self.sa1.out_channels, [4 * c, 2 * c])
        self.fp1 = FeaturePropagation(2 * c + 3, [2 * c, out_channels])
        self.out_channels = out_channels

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3)`` normalized points -> ``(B, N, D_g)`` per-point features."""
        xyz1, f1 = self.sa1(xyz, None)
        xyz2, f2 = self.sa2(xyz1, f1)
        f1 = self.fp2(xyz1, xyz2, f1, f2)
        return self.fp1(xyz, xyz1, xyz, f1)
