"""The PriorPose network: tokens, fusion, heads; its config and named presets.

Convention: the network takes :class:`~priorpose.models.io.NetInputs` (camera-frame points in
metres, a crop, an NOCS prior) and returns :class:`~priorpose.models.io.NetOutputs`, whose pose
follows ``p_cam = ||s|| R p_nocs + t`` (see :mod:`priorpose.core.pose`). Internally the observed points
are centred on their mean ``c`` and divided by a robust radius ``rho`` (a quantile of the
distances to ``c``); translation is predicted as ``t = c + rho t_n`` and size as ``s = rho s_n``,
so the network sees the same numbers at any distance and object size.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import torch
from torch import nn

from priorpose.checks import dataclass_from_dict
from priorpose.errors import ConfigError, InvalidInputError, UnknownNameError
from priorpose.models.heads import DeformationHead, NocsHead, PoseRegressor
from priorpose.models.image_encoders import ImageEncoder, build_image_encoder
from priorpose.models.io import NetInputs, NetOutputs
from priorpose.models.pointnet2 import GeometryRouting, PointNet2Encoder, geometry_routing
from priorpose.models.tokens import ObservationTokenizer, PriorTokenizer
from priorpose.models.transformer import (
    DenseTransformer,
    SeededTransformer,
    SeedRouting,
    build_routing,
)

# PRESETS comes from the module __getattr__ (the registry owns the architectures)
__all__ = ["ModelConfig", "PRESETS", "get_preset", "PriorPoseNet",  # noqa: F822
           "NetRouting", "network_routing", "normalize_points"]

_FUSIONS = ("seeded", "dense")
_VARIANTS = ("joint", "serial", "noprior")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`PriorPoseNet` (defaults: the paper's).

    Attributes:
        d_model: token width ``D``.
        n_blocks: fusion blocks.
        n_heads: attention heads ``H``.
        n_obs_seeds: ``K_o`` observation seeds (FPS).
        n_prior_seeds: ``K_p`` prior seeds (FPS).
        knn_k: same-stream seeds visible to each token.
        gamma: strength of the geometry-quality logit bias.
        use_geo_gate: use ``q_hat`` (token gate and logit bias).
        regather_seeds: re-read seed features from the updated tokens at each block.
        mlp_ratio: hidden width of the transformer MLPs, times ``D``.
        dropout: dropout in the transformer.
        n_obs: ``N_obs`` observed points the model is trained with (any count >= the first
            PointNet++ level works at inference).
        n_prior: ``N_prior`` prior points (fixed: one learnable embedding each).
        crop_size: side ``S`` of the square crop (pixels).
        n_categories: embedding tables of the prior tokens (1 to share them).
        categories: category names in class-id order (``category_id`` indexes this).
        image_encoder: a registered image encoder (``priorpose backends`` lists them;
            plugins add more through ``priorpose_register_image_encoders``).
        image_encoder_params: its keyword parameters.
        d_geo: ``D_g`` PointNet++ feature width.
        d_pos: ``D_p`` coordinate-MLP width.
        pn2_width: base width of the PointNet++ MLPs.
        pn2_npoints: centres of the two PointNet++ levels.
        pn2_radii: ball radii per level (units of the robust radius).
        pn2_nsamples: ball sizes per level.
        pose_hidden: width of the pose regressor.
        fusion: ``"seeded"`` (paper) or ``"dense"`` (full self-attention, ablation).
        variant: ``"joint"`` (paper), ``"serial"`` (deform, then align on the detached deformed
            prior) or ``"noprior"`` (observation stream only).
        use_deformation: predict ``Delta``; off gives ``P_model = P_prior``.
        radius_quantile: quantile of point-to-centre distances used as the robust radius.
    """

    d_model: int = 256
    n_blocks: int = 6
    n_heads: int = 4
    n_obs_seeds: int = 96
    n_prior_seeds: int = 64
    knn_k: int = 32
    gamma: float = 0.2
    use_geo_gate: bool = True
    regather_seeds: bool = False
    mlp_ratio: float = 2.0
    dropout: float = 0.0
    n_obs: int = 1024
    n_prior: int = 512
    crop_size: int = 224
    n_categories: int = 1
    categories: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
    image_encoder: str = "cnn"
    image_encoder_params: dict[str, Any] = field(default_factory=dict)
    d_geo: int = 128
    d_pos: int = 64
    pn2_width: int = 32
    pn2_npoints: tuple[int, int] = (256, 64)
    pn2_radii: tuple[tuple[float, ...], ...] = ((0.2, 0.4), (0.4, 0.8))
    pn2_nsamples: tuple[tuple[int, ...], ...] = ((16, 32), (16, 32))
    pose_hidden: int = 256
    fusion: Literal["seeded", "dense"] = "seeded"
    variant: Literal["joint", "serial", "noprior"] = "joint"
    use_deformation: bool = True
    radius_quantile: float = 0.9

    def __post_init__(self) -> None:
        if self.fusion not in _FUSIONS:
            raise ConfigError(f"fusion {self.fusion!r} is not valid. Valid: {list(_FUSIONS)}")
        if self.variant not in _VARIANTS:
            raise ConfigError(f"variant {self.variant!r} is not valid. Valid: {list(_VARIANTS)}")
        if self.d_model % self.n_heads:
            raise ConfigError(f"d_model {self.d_model} must be divisible by n_heads {self.n_heads}")
        if self.n_categories not in (1, len(self.categories)):
            raise ConfigError(f"n_categories must be 1 or len(categories)={len(self.categories)}")
        if min(self.knn_k, self.n_obs_seeds, self.n_prior_seeds, self.n_blocks) < 1:
            raise ConfigError("knn_k, n_obs_seeds, n_prior_seeds and n_blocks must be >= 1")
        if not 0.0 < self.radius_quantile <= 1.0:
            raise ConfigError(f"radius_quantile must be in (0, 1], got {self.radius_quantile}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Build from a plain dict (YAML/JSON); lists become tuples.

        Raises:
            ConfigError: an unknown key (the message lists the valid ones) or a bad value.
        """
        def tup(x: Any) -> Any:
            return tuple(tup(v) for v in x) if isinstance(x, (list, tuple)) else x

        def convert(key: str, value: Any) -> Any:
            return dict(value) if key == "image_encoder_params" else tup(value)

        return dataclass_from_dict(cls, d, where="model config", convert=convert)

    def to_dict(self) -> dict[str, Any]:
        """A JSON/YAML-friendly dict that :meth:`from_dict` reads back."""
        def lst(x: Any) -> Any:
            return [lst(v) for v in x] if isinstance(x, tuple) else x

        return {f.name: lst(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)


def get_preset(name: str) -> ModelConfig:
    """A named architecture (``paper``, ``cpu-small``) of
    :data:`~priorpose.models.registry.ARCHITECTURES` (raises :class:`UnknownNameError` listing
    them)."""
    from priorpose.models.registry import ARCHITECTURES

    if name not in ARCHITECTURES:
        raise UnknownNameError("model preset", name, ARCHITECTURES)
    return ARCHITECTURES[name]


def __getattr__(name: str) -> Any:
    if name == "PRESETS":  # the named architectures; owned by the model registry
        from priorpose.models.registry import ARCHITECTURES

        return ARCHITECTURES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def normalize_points(points: torch.Tensor, quantile: float = 0.9, min_radius: float = 1e-3
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Centre ``(B, N, 3)`` points on their mean and divide by a robust radius.

    Returns:
        ``xyz_n`` ``(B, N, 3)``, centre ``c`` ``(B, 3)`` (same unit as the input), radius
        ``rho`` ``(B,)`` (the ``quantile`` of the distances to ``c``, at least ``min_radius``).
    """
    c = points.mean(1)
    d = (points - c.unsqueeze(1)).norm(dim=-1)
    rho = torch.quantile(d, quantile, dim=1).clamp_min(min_radius)
    return (points - c.unsqueeze(1)) / rho.view(-1, 1, 1), c, rho


class NetRouting(NamedTuple):
    """Every neighbourhood :class:`PriorPoseNet` uses, from the input points and prior alone
    (no learned feature): :meth:`PriorPoseNet.routing`.

    Attributes:
        geometry: PointNet++'s centres, ball groups and interpolation neighbours.
        seeds: the seeded transformer's seeds, kNN mask and quality scores (None for the
            dense fusion). The ``serial`` variant's second pass routes on its own output and
            always computes its routing itself.
    """

    geometry: GeometryRouting
    seeds: SeedRouting | None


@torch.no_grad()
def network_routing(cfg: ModelConfig, points: torch.Tensor, prior: torch.Tensor | None = None
                    ) -> NetRouting:
    """The neighbourhoods a :class:`PriorPoseNet` of config ``cfg`` uses for ``points``
    ``(B, N, 3)`` (camera frame, m) and ``prior`` ``(B, M, 3)`` (NOCS; ignored by
    ``noprior``): computed from the normalized points exactly as the network's forward
    computes them. Needs no weights."""
    xyz, _, _ = normalize_points(points, cfg.radius_quantile)
    geometry = geometry_routing(xyz, cfg.pn2_npoints, cfg.pn2_radii, cfg.pn2_nsamples)
    seeds = None
    if cfg.fusion == "seeded":
        seeds = build_routing(xyz, None if cfg.variant == "noprior" else prior, cfg.n_obs_seeds,
                              cfg.n_prior_seeds, cfg.knn_k)
    return NetRouting(geometry, seeds)


class _Fusion(nn.Module):
    """One fusion pass: the configured transformer plus the two source tags."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        D = cfg.d_model
        self.tag_obs = nn.Parameter(torch.randn(D) * 0.02)
        self.tag_prior = nn.Parameter(torch.randn(D) * 0.02)
        self.net: nn.Module
        if cfg.fusion == "seeded":
            self.net = SeededTransformer(D, cfg.n_heads, cfg.n_blocks, cfg.n_obs_seeds,
                                         cfg.n_prior_seeds, cfg.knn_k, cfg.gamma, cfg.use_geo_gate,
                                         cfg.regather_seeds, cfg.mlp_ratio, cfg.dropout)
        else:
            self.net = DenseTransformer(D, cfg.n_heads, cfg.n_blocks, cfg.mlp_ratio, cfg.dropout)

    def forward(self, t_obs: torch.Tensor, xyz: torch.Tensor, t_prior: torch.Tensor | None,
                prior_xyz: torch.Tensor | None, routing: SeedRouting | None = None
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        t_prior = None if t_prior is None else t_prior + self.tag_prior
        return self.net(t_obs + self.tag_obs, xyz, t_prior, prior_xyz, routing)


class PriorPoseNet(nn.Module):
    """Observed points + crop + category prior -> NOCS, reliability, canonical model, pose.

    Args:
        cfg: the architecture.
        image_encoder: an already built encoder; None builds ``cfg.image_encoder`` from the
            plugin registry (:func:`~priorpose.models.image_encoders.build_image_encoder`).
    """

    def __init__(self, cfg: ModelConfig, image_encoder: ImageEncoder | None = None):
        super().__init__()
        self.cfg = cfg
        D = cfg.d_model
        image = image_encoder or build_image_encoder(cfg.image_encoder, cfg.image_encoder_params)
        geometry = PointNet2Encoder(cfg.d_geo, cfg.pn2_npoints, cfg.pn2_radii, cfg.pn2_nsamples,
                                    cfg.pn2_width)
        self.obs_tokens = ObservationTokenizer(D, geometry, image, cfg.d_pos)
        self.fusion = _Fusion(cfg)
        self.nocs_head = NocsHead(D)
        self.pose_head = PoseRegressor(D, cfg.pose_hidden)
        if cfg.variant != "noprior":
            self.prior_tokens = PriorTokenizer(D, cfg.n_prior, cfg.n_categories)
            if cfg.use_deformation:
                self.deform_head = DeformationHead(D)
        if cfg.variant == "serial":
            self.prior_tokens_2 = PriorTokenizer(D, cfg.n_prior, cfg.n_categories)
            self.fusion_2 = _Fusion(cfg)

    def routing(self, points: torch.Tensor, prior: torch.Tensor | None = None) -> NetRouting:
        """:func:`network_routing` of this network's config."""
        return network_routing(self.cfg, points, prior)

    def forward(self, inputs: NetInputs, routing: NetRouting | None = None) -> NetOutputs:
        """Run the network.

        Args:
            inputs: points, crop, crop index, category id and (but for ``noprior``) prior of
                ``B`` objects (shapes, units and frames: :class:`~priorpose.models.io.NetInputs`).
            routing: :meth:`routing` of these points and prior, computed elsewhere (an ONNX
                graph takes it as inputs, docs/deploy.md); None computes it here. Either way
                the outputs are the same.

        Returns:
            NOCS, reliability, reconstruction (None for ``noprior``) and pose
            (:class:`~priorpose.models.io.NetOutputs`).

        Raises:
            InvalidInputError: ``inputs`` is not a :class:`NetInputs`, or lacks the prior its
                variant needs.
            ShapeError: a field has the wrong shape.
        """
        cfg = self.cfg
        if not isinstance(inputs, NetInputs):
            raise InvalidInputError(
                f"PriorPoseNet takes a NetInputs (priorpose.models.io), got "
                f"{type(inputs).__name__}; a training batch dict becomes one by split_batch")
        inputs.check()
        points, crop = inputs.points, inputs.crop
        xyz, centre, rho = normalize_points(points, cfg.radius_quantile)
        geometry, seeds = routing if routing is not None else (None, None)
        t_obs = self.obs_tokens(xyz, crop, inputs.crop_index, geometry)
        cid = inputs.category_id

        model: torch.Tensor | None = None
        if cfg.variant == "noprior":
            f_obs, _ = self.fusion(t_obs, xyz, None, None, seeds)
        else:
            if inputs.prior is None:
                raise InvalidInputError(f"variant {cfg.variant!r} needs inputs.prior")
            prior = inputs.prior
            f_obs, f_prior = self.fusion(t_obs, xyz, self.prior_tokens(prior, cid), prior, seeds)
            model = prior + self.deform_head(f_prior) if cfg.use_deformation else prior
            if cfg.variant == "serial":
                ref = model.detach()
                f_obs, _ = self.fusion_2(t_obs, xyz, self.prior_tokens_2(ref, cid), ref)

        nocs, reliability = self.nocs_head(f_obs)
        R, t_n, s_n = self.pose_head(nocs, xyz, f_obs)
        return NetOutputs(
            nocs=nocs,
            reliability=reliability,
            model=model,
            rotation=R,
            translation=centre + rho.unsqueeze(-1) * t_n,
            size=rho.unsqueeze(-1) * s_n,
        )
