"""Reference-guided seeded transformer (paper Sec. 3.2) and the dense fusion of the ablation.

Both fusions take the two token streams with their coordinates and return updated features:
``forward(obs_tokens (B, N, D), obs_xyz (B, N, 3), prior_tokens (B, M, D) | None,
prior_xyz (B, M, 3) | None) -> (F_obs (B, N, D), F_prior (B, M, D) | None)``.
Observation coordinates are the normalized camera-frame points, prior coordinates are NOCS;
distances are only ever taken within a stream.

Seeded fusion: ``K_o`` observation and ``K_p`` prior seeds chosen once by FPS; per block,
pre-norm seed self-attention + MLP, then token-to-seed attention (tokens are queries, seeds keys
and values) under the additive mask ``M = M_knn + M_geo``, + MLP. Memory is ``O(L K)``: the
largest tensor is the ``(B, H, L, K)`` logit block, never ``L x L``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from priorpose.errors import ConfigError
from priorpose.models.ops import farthest_point_sampling, gather_points, knn

__all__ = [
    "SeedRouting",
    "geometry_quality",
    "build_routing",
    "build_routing_reference",
    "routing_bias",
    "Attention",
    "SeededTransformer",
    "DenseTransformer",
]


def geometry_quality(points: torch.Tensor, seeds: torch.Tensor, k: int,
                     eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """The parameter-free geometry-quality score ``q_hat`` of every point of one stream.

    ``d_i`` = mean distance to the ``k`` nearest seeds, ``sigma`` = mean of ``d_i`` over the
    stream, ``q_i = exp(-0.5 (d_i / sigma)^2)``, ``q_hat = clip(q / (mean q + eps), 0, 1)``.

    Args:
        points: ``(B, N, 3)`` the stream's points.
        seeds: ``(B, K, 3)`` the stream's seed points (``k <= K``).

    Returns:
        ``q_hat`` ``(B, N)`` and the seed neighbourhoods ``idx`` ``(B, N, k)`` into ``seeds``.
    """
    dist2, idx = knn(points, seeds, k)
    d = dist2.clamp_min(0).sqrt().mean(-1)  # (B, N)
    sigma = d.mean(-1, keepdim=True).clamp_min(eps)
    q = torch.exp(-0.5 * (d / sigma) ** 2)
    q_hat = (q / (q.mean(-1, keepdim=True) + eps)).clamp(0.0, 1.0)
    return q_hat, idx


class SeedRouting(NamedTuple):
    """Which seeds each token may attend to, and the quality scores of tokens and seeds.

    Token order is ``[obs (N); prior (M)]``, seed order ``[obs seeds (K_o); prior seeds (K_p)]``.

    Attributes:
        seed_obs: ``(B, K_o)`` indices of the observation seeds into the observation stream.
        seed_prior: ``(B, K_p)`` indices into the prior stream, or None without a prior stream.
        allowed: ``(B, L, K)`` bool, ``True`` where token ``t`` may attend to seed ``u``.
        q_tokens: ``(B, L)`` ``q_hat`` of every token.
        q_seeds: ``(B, K)`` ``q_hat`` of every seed (its own token's score).
    """

    seed_obs: torch.Tensor
    seed_prior: torch.Tensor | None
    allowed: torch.Tensor
    q_tokens: torch.Tensor
    q_seeds: torch.Tensor


def _stream(xyz: torch.Tensor, n_seeds: int, knn_k: int, eps: float):
    K = min(n_seeds, xyz.shape[1])
    seed_idx = farthest_point_sampling(xyz, K)
    q, nbr = geometry_quality(xyz, gather_points(xyz, seed_idx), min(knn_k, K), eps)
    return seed_idx, q, nbr, K


def _prior_stream(prior_xyz: torch.Tensor, n_seeds: int, knn_k: int, eps: float):
    """:func:`_stream` of the prior clouds ``(B, M, 3)``, each computed alone (``B = 1``) and
    kept by the cloud's bytes (:func:`_prior_stream_of`): a category's prior is the same cloud
    in every frame, one prior's seeds never depend on the batch it came in, and a frame of
    known categories costs a cache look-up per object (measured: FPS + kNN of the prior
    stream were ~1 ms of the network's ~30 per object, one thread). Recorded graphs (tracing,
    export, ``torch.compile``) and gradients through the coordinates compute them in the
    batch instead."""
    if (torch.jit.is_tracing() or torch.jit.is_scripting() or torch.compiler.is_compiling()
            or prior_xyz.device.type != "cpu" or prior_xyz.requires_grad):
        return _stream(prior_xyz, n_seeds, knn_k, eps)
    rows = [_prior_stream_of(c.contiguous().numpy().tobytes(), tuple(c.shape), c.dtype,
                             n_seeds, knn_k, eps) for c in prior_xyz]
    s, q, nbr = (torch.stack(parts) for parts in zip(*rows))
    return s, q, nbr, s.shape[1]


@functools.lru_cache(maxsize=64)
def _prior_stream_of(data: bytes, shape: tuple[int, ...], dtype: torch.dtype, n_seeds: int,
                     knn_k: int, eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Seeds ``(K,)``, ``q_hat`` ``(M,)`` and seed neighbourhoods ``(M, k)`` of one prior
    cloud given by its bytes (parameter-free, so no weight change can make an entry stale)."""
    cloud = torch.frombuffer(bytearray(data), dtype=dtype).reshape(1, *shape)
    s, q, nbr, _ = _stream(cloud, n_seeds, knn_k, eps)
    return s[0], q[0], nbr[0]


def _true_like(idx: torch.Tensor) -> torch.Tensor:
    # a tensor source, not the scalar ``True``: the TorchScript tracer has no scatter_ for a
    # bool scalar (docs/deploy.md)
    return torch.ones(idx.shape, dtype=torch.bool, device=idx.device)


@torch.no_grad()
def build_routing(obs_xyz: torch.Tensor, prior_xyz: torch.Tensor | None, n_obs_seeds: int,
                  n_prior_seeds: int, knn_k: int, eps: float = 1e-6) -> SeedRouting:
    """Seeds, the kNN visibility mask and ``q_hat`` for both streams (no gradient).

    An observation token sees its ``k`` nearest observation seeds and every prior seed; a prior
    token its ``k`` nearest prior seeds and every observation seed. ``k`` and the seed counts
    are clamped to the stream sizes.

    Args:
        obs_xyz: ``(B, N, 3)``.
        prior_xyz: ``(B, M, 3)`` or None (observation stream only).
    """
    B, N, _ = obs_xyz.shape
    s_o, q_o, nbr_o, Ko = _stream(obs_xyz, n_obs_seeds, knn_k, eps)
    if prior_xyz is None:
        allowed = torch.zeros(B, N, Ko, dtype=torch.bool, device=obs_xyz.device)
        allowed.scatter_(2, nbr_o, _true_like(nbr_o))
        return SeedRouting(s_o, None, allowed, q_o, torch.gather(q_o, 1, s_o))
    M = prior_xyz.shape[1]
    s_p, q_p, nbr_p, Kp = _prior_stream(prior_xyz, n_prior_seeds, knn_k, eps)
    allowed = torch.zeros(B, N + M, Ko + Kp, dtype=torch.bool, device=obs_xyz.device)
    allowed[:, :N].scatter_(2, nbr_o, _true_like(nbr_o))
    allowed[:, :N, Ko:] = True
    allowed[:, N:, Ko:].scatter_(2, nbr_p, _true_like(nbr_p))
    allowed[:, N:, :Ko] = True
    q_seeds = torch.cat([torch.gather(q_o, 1, s_o), torch.gather(q_p, 1, s_p)], 1)
    return SeedRouting(s_o, s_p, allowed, torch.cat([q_o, q_p], 1), q_seeds)


def build_routing_reference(obs_xyz: torch.Tensor, prior_xyz: torch.Tensor | None,
                            n_obs_seeds: int, n_prior_seeds: int, knn_k: int,
                            eps: float = 1e-6) -> SeedRouting:
    """Loop version of :func:`build_routing` (per token: sort seed distances, mark the mask)."""
    streams = [obs_xyz] + ([prior_xyz] if prior_xyz is not None else [])
    counts = [n_obs_seeds, n_prior_seeds]
    B = obs_xyz.shape[0]
    seeds, qs, nbrs = [], [], []
    for xyz, n in zip(streams, counts):
        K = min(n, xyz.shape[1])
        k = min(knn_k, K)
        s = farthest_point_sampling(xyz, K)
        q = torch.empty(B, xyz.shape[1])
        nbr = torch.empty(B, xyz.shape[1], k, dtype=torch.long)
        for b in range(B):
            sp = xyz[b, s[b]]
            d = torch.empty(xyz.shape[1])
            for i in range(xyz.shape[1]):
                di = ((sp - xyz[b, i]) ** 2).sum(-1).sqrt()
                order = torch.argsort(di, stable=True)[:k]
                nbr[b, i], d[i] = order, di[order].mean()
            qi = torch.exp(-0.5 * (d / max(float(d.mean()), eps)) ** 2)
            q[b] = (qi / (qi.mean() + eps)).clamp(0, 1)
        seeds.append(s)
        qs.append(q)
        nbrs.append(nbr)
    sizes = [x.shape[1] for x in streams]
    Ks = [s.shape[1] for s in seeds]
    allowed = torch.zeros(B, sum(sizes), sum(Ks), dtype=torch.bool)
    for b in range(B):
        for si in range(len(streams)):
            t0, u0 = sum(sizes[:si]), sum(Ks[:si])
            for i in range(sizes[si]):
                for u in range(sum(Ks)):
                    same = u0 <= u < u0 + Ks[si]
                    allowed[b, t0 + i, u] = (u - u0) in nbrs[si][b, i].tolist() if same else True
    q_seeds = torch.cat([torch.gather(q, 1, s) for q, s in zip(qs, seeds)], 1)
    return SeedRouting(seeds[0], seeds[1] if len(seeds) > 1 else None, allowed,
                       torch.cat(qs, 1), q_seeds)


def routing_bias(routing: SeedRouting, gamma: float, use_geo_gate: bool) -> torch.Tensor:
    """The additive mask ``M = M_knn + M_geo`` ``(B, L, K)``: ``-inf`` where not allowed, else
    ``gamma (q_t + q_u)`` (or 0 without the geometry gate)."""
    allowed = routing.allowed
    if use_geo_gate:
        val = gamma * (routing.q_tokens.unsqueeze(-1) + routing.q_seeds.unsqueeze(-2))
    else:
        val = torch.zeros(allowed.shape, dtype=routing.q_tokens.dtype, device=allowed.device)
    return val.masked_fill(~allowed, float("-inf"))


class Attention(nn.Module):
    """Multi-head attention ``softmax(Q K^T / sqrt(d) + M) V`` with an optional additive mask.

    Args:
        dim: model width ``D`` (divisible by ``heads``).
        heads: ``H``.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ConfigError(f"model width {dim} must be divisible by the number of heads {heads}")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, bias: torch.Tensor | None = None
                ) -> torch.Tensor:
        """Queries ``x`` ``(B, L, D)``, keys/values ``ctx`` ``(B, K, D)``, ``bias`` ``(B, L, K)``."""
        B, L, D = x.shape
        H = self.heads
        q = self.q(x).view(B, L, H, D // H).transpose(1, 2)
        k, v = self.kv(ctx).view(B, ctx.shape[1], 2, H, D // H).permute(2, 0, 3, 1, 4)
        mask = bias.unsqueeze(1) if bias is not None else None
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.out(o.transpose(1, 2).reshape(B, L, D))


def _ffn(dim: int, ratio: float, dropout: float) -> nn.Sequential:
    h = int(dim * ratio)
    return nn.Sequential(nn.Linear(dim, h), nn.GELU(), nn.Dropout(dropout), nn.Linear(h, dim))


class SeededBlock(nn.Module):
    """One block: pre-norm seed self-attention + MLP, then gated token-to-seed attention + MLP."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm_z1, self.norm_z2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.seed_attn, self.seed_mlp = Attention(dim, heads), _ffn(dim, mlp_ratio, dropout)
        self.norm_t1, self.norm_kv, self.norm_t2 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.cross_attn, self.tok_mlp = Attention(dim, heads), _ffn(dim, mlp_ratio, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, tokens: torch.Tensor, seeds: torch.Tensor, bias: torch.Tensor,
                gate: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens`` ``(B, L, D)``, ``seeds`` ``(B, K, D)``, ``bias`` ``(B, L, K)``,
        ``gate`` ``(B, L)`` or None -> updated tokens and seeds."""
        z = self.norm_z1(seeds)
        seeds = seeds + self.drop(self.seed_attn(z, z))
        seeds = seeds + self.drop(self.seed_mlp(self.norm_z2(seeds)))
        h = self.norm_t1(tokens)
        if gate is not None:
            h = h * gate.unsqueeze(-1)
        tokens = tokens + self.drop(self.cross_attn(h, self.norm_kv(seeds), bias))
        tokens = tokens + self.drop(self.tok_mlp(self.norm_t2(tokens)))
        return tokens, seeds


class SeededTransformer(nn.Module):
    """Reference-guided seeded fusion of observation and prior tokens.

    Args:
        dim: ``D``.
        heads: ``H``.
        n_blocks: number of blocks.
        n_obs_seeds: ``K_o``.
        n_prior_seeds: ``K_p``.
        knn_k: ``k`` same-stream seeds visible to each token.
        gamma: strength of the geometry-quality logit bias.
        use_geo_gate: apply ``q_hat`` (token gate and logit bias); off leaves ``M = M_knn``.
        regather_seeds: re-read seed features from the updated tokens at the start of every
            block after the first, instead of carrying the seed pool forward (paper: not).
        mlp_ratio: hidden width of the residual MLPs, times ``D``.
        dropout: dropout on residual branches.
    """

    def __init__(self, dim: int = 256, heads: int = 4, n_blocks: int = 6, n_obs_seeds: int = 96,
                 n_prior_seeds: int = 64, knn_k: int = 32, gamma: float = 0.2,
                 use_geo_gate: bool = True, regather_seeds: bool = False, mlp_ratio: float = 2.0,
                 dropout: float = 0.0):
        super().__init__()
        self.blocks = nn.ModuleList(SeededBlock(dim, heads, mlp_ratio, dropout)
                                    for _ in range(n_blocks))
        self.norm_out = nn.LayerNorm(dim)
        self.n_obs_seeds, self.n_prior_seeds, self.knn_k = n_obs_seeds, n_prior_seeds, knn_k
        self.gamma, self.use_geo_gate, self.regather_seeds = gamma, use_geo_gate, regather_seeds

    def routing(self, obs_xyz: torch.Tensor, prior_xyz: torch.Tensor | None) -> SeedRouting:
        """The seeds and mask used for these coordinates (see :func:`build_routing`)."""
        return build_routing(obs_xyz, prior_xyz, self.n_obs_seeds, self.n_prior_seeds, self.knn_k)

    def forward(self, obs_tokens: torch.Tensor, obs_xyz: torch.Tensor,
                prior_tokens: torch.Tensor | None = None, prior_xyz: torch.Tensor | None = None,
                routing: SeedRouting | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """See the module docstring; ``routing``: :meth:`routing` of these coordinates (None
        computes it)."""
        N = obs_tokens.shape[1]
        r = routing if routing is not None else self.routing(obs_xyz, prior_xyz)
        tokens = obs_tokens if prior_tokens is None else torch.cat([obs_tokens, prior_tokens], 1)
        seed_idx = r.seed_obs if r.seed_prior is None else torch.cat([r.seed_obs, r.seed_prior + N], 1)
        bias = routing_bias(r, self.gamma, self.use_geo_gate).to(tokens.dtype)
        gate = r.q_tokens.to(tokens.dtype) if self.use_geo_gate else None
        seeds = gather_points(tokens, seed_idx)
        for i, block in enumerate(self.blocks):
            if self.regather_seeds and i > 0:
                seeds = gather_points(tokens, seed_idx)
            tokens, seeds = block(tokens, seeds, bias, gate)
        tokens = self.norm_out(tokens)
        return tokens[:, :N], (tokens[:, N:] if prior_tokens is not None else None)


class DenseBlock(nn.Module):
    """Pre-norm self-attention over all tokens + MLP."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn, self.mlp = Attention(dim, heads), _ffn(dim, mlp_ratio, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        h = self.norm1(tokens)
        tokens = tokens + self.drop(self.attn(h, h))
        return tokens + self.drop(self.mlp(self.norm2(tokens)))


class DenseTransformer(nn.Module):
    """Ablation: full self-attention over the ``L = N + M`` tokens (``O(L^2)`` memory).

    Same call signature as :class:`SeededTransformer`; coordinates are ignored (the tokens
    already carry them through their positional MLPs).
    """

    def __init__(self, dim: int = 256, heads: int = 4, n_blocks: int = 6, mlp_ratio: float = 2.0,
                 dropout: float = 0.0):
        super().__init__()
        self.blocks = nn.ModuleList(DenseBlock(dim, heads, mlp_ratio, dropout)
                                    for _ in range(n_blocks))
        self.norm_out = nn.LayerNorm(dim)

    def forward(self, obs_tokens: torch.Tensor, obs_xyz: torch.Tensor,
                prior_tokens: torch.Tensor | None = None, prior_xyz: torch.Tensor | None = None,
                routing: None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """See the module docstring (dense fusion has no routing: ``routing`` must be None)."""
        N = obs_tokens.shape[1]
        tokens = obs_tokens if prior_tokens is None else torch.cat([obs_tokens, prior_tokens], 1)
        for block in self.blocks:
            tokens = block(tokens)
        tokens = self.norm_out(tokens)
        return tokens[:, :N], (tokens[:, N:] if prior_tokens is not None else None)
