import math

import pytest
import torch

from priorpose.models.ops import farthest_point_sampling, knn
from priorpose.models.transformer import (
    DenseTransformer,
    SeededTransformer,
    build_routing,
    build_routing_reference,
    geometry_quality,
    routing_bias,
)


def test_q_hat_hand_example():
    # points at x = 0, 1, 3; FPS seeds = {0, 3}; k = 1: d = (0, 1, 0), sigma = 1/3,
    # q = (1, e^-4.5, 1), mean q = (2 + e^-4.5) / 3 -> q_hat = (1, 3 e^-4.5 / (2 + e^-4.5), 1).
    pts = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0]]], dtype=torch.float64)
    seeds = pts[:, farthest_point_sampling(pts, 2)[0]]
    assert seeds[0, :, 0].tolist() == [0.0, 3.0]
    q, idx = geometry_quality(pts, seeds, 1, eps=0.0)
    e = math.exp(-4.5)
    assert q[0].tolist() == pytest.approx([1.0, 3 * e / (2 + e), 1.0], abs=1e-12)
    assert idx[0, :, 0].tolist() == [0, 0, 1]
    # k = 2: every d_i = 1.5, so q_i = e^-0.5 for all and q_hat = 1
    q2, _ = geometry_quality(pts, seeds, 2, eps=0.0)
    assert q2[0].tolist() == pytest.approx([1.0, 1.0, 1.0])


@pytest.fixture
def streams():
    g = torch.Generator().manual_seed(0)
    return torch.randn(2, 30, 3, generator=g), torch.rand(2, 20, 3, generator=g) - 0.5


def test_mask_each_token_sees_its_knn_seeds_and_all_other_stream_seeds(streams):
    obs, prior = streams
    Ko, Kp, k = 8, 6, 3
    r = build_routing(obs, prior, Ko, Kp, k)
    assert r.allowed.shape == (2, 50, Ko + Kp)
    for b in range(2):
        _, nn_o = knn(obs[b:b + 1], obs[b:b + 1, r.seed_obs[b]], k)
        _, nn_p = knn(prior[b:b + 1], prior[b:b + 1, r.seed_prior[b]], k)
        for i in range(30):
            want = set(nn_o[0, i].tolist()) | set(range(Ko, Ko + Kp))
            assert set(torch.nonzero(r.allowed[b, i])[:, 0].tolist()) == want
        for j in range(20):
            want = set(range(Ko)) | {Ko + u for u in nn_p[0, j].tolist()}
            assert set(torch.nonzero(r.allowed[b, 30 + j])[:, 0].tolist()) == want
    assert r.allowed.sum(-1).eq(k + Kp).logical_or(r.allowed.sum(-1).eq(k + Ko)).all()


def test_routing_matches_reference(streams):
    obs, prior = streams
    fast = build_routing(obs, prior, 8, 6, 3)
    ref = build_routing_reference(obs, prior, 8, 6, 3)
    assert torch.equal(fast.allowed, ref.allowed)
    assert torch.equal(fast.seed_obs, ref.seed_obs) and torch.equal(fast.seed_prior, ref.seed_prior)
    assert torch.allclose(fast.q_tokens, ref.q_tokens, atol=1e-5)
    assert torch.allclose(fast.q_seeds, ref.q_seeds, atol=1e-5)


def test_prior_stream_is_the_same_from_the_cache_in_any_batch(streams):
    # a category's prior is the same cloud in every frame: its seeds, q_hat and neighbourhoods
    # are kept by the cloud's bytes; from the cache, in another batch order or with the prior
    # repeated, every routing tensor equals the batch's own computation
    from priorpose.models import transformer

    obs, prior = streams
    transformer._prior_stream_of.cache_clear()
    first = build_routing(obs, prior, 8, 6, 3)
    assert transformer._prior_stream_of.cache_info().currsize == 2
    again = build_routing(obs, prior, 8, 6, 3)
    idx = torch.tensor([1, 0, 1])
    shuffled = build_routing(obs[idx], prior[idx], 8, 6, 3)
    with torch.enable_grad():  # a prior that needs a gradient is routed in the batch, uncached
        batched = build_routing(obs, prior.clone().requires_grad_(), 8, 6, 3)
    assert transformer._prior_stream_of.cache_info().currsize == 2
    for name in first._fields:
        assert torch.equal(getattr(first, name), getattr(again, name)), name
        assert torch.equal(getattr(first, name), getattr(batched, name)), name
        assert torch.equal(getattr(first, name)[idx], getattr(shuffled, name)), name


def test_routing_without_prior_stream(streams):
    obs, _ = streams
    r = build_routing(obs, None, 8, 6, 3)
    assert r.allowed.shape == (2, 30, 8) and r.seed_prior is None
    assert r.allowed.sum(-1).eq(3).all()


def test_bias_values(streams):
    obs, prior = streams
    r = build_routing(obs, prior, 8, 6, 3)
    bias = routing_bias(r, 0.2, True)
    ok = r.allowed
    want = 0.2 * (r.q_tokens.unsqueeze(-1) + r.q_seeds.unsqueeze(-2))
    assert torch.isinf(bias[~ok]).all() and torch.allclose(bias[ok], want[ok])
    assert routing_bias(r, 0.2, False)[ok].abs().max() == 0


def test_masked_seeds_do_not_influence_tokens(streams):
    """Changing a seed's features that a token cannot see leaves that token unchanged."""
    obs, prior = streams
    torch.manual_seed(0)
    net = SeededTransformer(16, 2, 1, 8, 6, 3).eval()
    r = net.routing(obs, prior)
    tokens = torch.randn(2, 50, 16)
    seeds = torch.randn(2, 14, 16)
    bias, gate = routing_bias(r, 0.2, True), r.q_tokens
    block = net.blocks[0]
    # isolate the token-to-seed step: no seed self-attention mixing
    h = block.norm_t1(tokens) * gate.unsqueeze(-1)
    out1 = block.cross_attn(h, block.norm_kv(seeds), bias)
    hidden = (~r.allowed[0, 0]).nonzero()[:, 0]
    seeds2 = seeds.clone()
    seeds2[0, hidden] += 10
    out2 = block.cross_attn(h, block.norm_kv(seeds2), bias)
    assert torch.allclose(out1[0, 0], out2[0, 0], atol=1e-6)
    assert not torch.allclose(out1[0, 1:], out2[0, 1:])


@pytest.mark.parametrize("regather", [False, True])
def test_seeded_and_dense_give_same_shapes(streams, regather):
    obs, prior = streams
    t_o, t_p = torch.randn(2, 30, 16), torch.randn(2, 20, 16)
    seeded = SeededTransformer(16, 2, 2, 8, 6, 3, regather_seeds=regather)
    dense = DenseTransformer(16, 2, 2)
    for net in (seeded, dense):
        f_o, f_p = net(t_o, obs, t_p, prior)
        assert f_o.shape == (2, 30, 16) and f_p.shape == (2, 20, 16)
        f_o, f_p = net(t_o, obs)
        assert f_o.shape == (2, 30, 16) and f_p is None
