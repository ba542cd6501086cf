"""PointNet++ (Qi et al., 2017): multi-scale set abstraction and feature propagation.

Gives per-point geometric features ``F_geo`` ``(B, N, D_g)`` of the observed cloud. Built on the
pure-torch ops of :mod:`priorpose.models.ops` (no compiled kernels).

Convention: the input cloud is expected normalized (centred, divided by the object's robust
radius, see :class:`~priorpose.models.priorpose_net.PriorPoseNet`), so the ball radii are in
units of the object radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from priorpose.errors import ConfigError
from priorpose.models.ops import (
    ball_query,
    farthest_point_sampling,
    gather_points,
    knn,
    three_nn_interpolate,
)

__all__ = ["GeometryRouting", "geometry_routing", "SetAbstraction", "FeaturePropagation",
           "PointNet2Encoder"]


class GeometryRouting(NamedTuple):
    """Which points PointNet++ groups and interpolates from: a function of the points alone.

    Attributes:
        centres1: ``(B, S1)`` FPS indices of the level-1 centres into the ``N`` points.
        groups1: per level-1 radius, ``(B, S1, ns)`` ball-query indices into the points.
        centres2: ``(B, S2)`` FPS indices of the level-2 centres into the level-1 centres.
        groups2: per level-2 radius, ``(B, S2, ns)`` indices into the level-1 centres.
        up2: ``(B, S1, k)`` the ``k <= 3`` nearest level-2 centres of each level-1 centre.
        up1: ``(B, N, k)`` the ``k <= 3`` nearest level-1 centres of each point.
    """

    centres1: torch.Tensor
    groups1: tuple[torch.Tensor, ...]
    centres2: torch.Tensor
    groups2: tuple[torch.Tensor, ...]
    up2: torch.Tensor
    up1: torch.Tensor


def _route(xyz: torch.Tensor, npoint: int, radii: Sequence[float], nsamples: Sequence[int]
           ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    idx = farthest_point_sampling(xyz, min(npoint, xyz.shape[1]))
    centres = gather_points(xyz, idx)
    return idx, tuple(ball_query(centres, xyz, r, ns) for r, ns in zip(radii, nsamples))


@torch.no_grad()
def geometry_routing(xyz: torch.Tensor, npoints: Sequence[int], radii: Sequence[Sequence[float]],
                     nsamples: Sequence[Sequence[int]]) -> GeometryRouting:
    """The routing of a two-level :class:`PointNet2Encoder` of these sizes (its constructor's
    arguments) for ``xyz`` ``(B, N, 3)`` normalized points: FPS centres and ball groups per
    level, then the 3 nearest coarser centres for each propagation."""
    c1, g1 = _route(xyz, npoints[0], radii[0], nsamples[0])
    xyz1 = gather_points(xyz, c1)
    c2, g2 = _route(xyz1, npoints[1], radii[1], nsamples[1])
    xyz2 = gather_points(xyz1, c2)
    _, up2 = knn(xyz1, xyz2, min(3, xyz2.shape[1]))
    _, up1 = knn(xyz, xyz1, min(3, xyz1.shape[1]))
    return GeometryRouting(c1, g1, c2, g2, up2, up1)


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

    def route(self, xyz: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """The centres ``(B, S)`` (FPS indices into ``xyz`` ``(B, N, 3)``) and, per radius,
        their ball groups ``(B, S, ns)``."""
        return _route(xyz, self.npoint, self.radii, self.nsamples)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None,
                route: tuple[torch.Tensor, Sequence[torch.Tensor]] | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``xyz`` ``(B, N, 3)``, ``feats`` ``(B, N, C)`` or None, ``route`` from
        :meth:`route` (None computes it) -> centres ``(B, S, 3)``, features
        ``(B, S, out_channels)``."""
        centre_idx, groups = route if route is not None else self.route(xyz)
        centres = gather_points(xyz, centre_idx)
        outs = []
        for r, idx, mlp in zip(self.radii, groups, self.mlps):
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
                feats_fine: torch.Tensor | None, feats_coarse: torch.Tensor,
                neighbours: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, n, 3)``, ``(B, m, 3)``, ``(B, n, C1)`` | None, ``(B, m, C2)`` -> ``(B, n, out)``;
        ``neighbours`` ``(B, n, k)``: the nearest coarse points of each fine one (None: found
        here)."""
        up = three_nn_interpolate(xyz_fine, xyz_coarse, feats_coarse, idx=neighbours)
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

    def routing(self, xyz: torch.Tensor) -> GeometryRouting:
        """The groups and neighbours :meth:`forward` uses for ``(B, N, 3)`` normalized points."""
        return geometry_routing(xyz, (self.sa1.npoint, self.sa2.npoint),
                                (self.sa1.radii, self.sa2.radii),
                                (self.sa1.nsamples, self.sa2.nsamples))

    def forward(self, xyz: torch.Tensor, routing: GeometryRouting | None = None) -> torch.Tensor:
        """``(B, N, 3)`` normalized points -> ``(B, N, D_g)`` per-point features; ``routing``
        from :meth:`routing` for these points (None computes it)."""
        r = routing if routing is not None else self.routing(xyz)
        xyz1, f1 = self.sa1(xyz, None, (r.centres1, r.groups1))
        xyz2, f2 = self.sa2(xyz1, f1, (r.centres2, r.groups2))
        f1 = self.fp2(xyz1, xyz2, f1, f2, r.up2)
        return self.fp1(xyz, xyz1, xyz, f1, r.up1)
