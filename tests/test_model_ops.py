import numpy as np
import pytest
import torch

from priorpose.errors import InvalidInputError, ShapeError
from priorpose.geometry import umeyama
from priorpose.models import ops, rotation_6d_to_matrix, sample_point_features, umeyama_batched
from tests.test_model_helpers import random_rotation


@pytest.fixture
def clouds():
    g = torch.Generator().manual_seed(0)
    return torch.rand(3, 40, 3, generator=g, dtype=torch.float64), torch.rand(
        3, 25, 3, generator=g, dtype=torch.float64)


def test_fps_matches_reference(clouds):
    a, _ = clouds
    assert torch.equal(ops.farthest_point_sampling(a, 10), ops.farthest_point_sampling_reference(a, 10))


def test_fps_cpu_path_equals_torch_ops():
    """The numpy loop of CPU clouds picks exactly the torch loop's indices (float32 and 64,
    ties and duplicates included), so no pose changes with the path."""
    g = torch.Generator().manual_seed(1)
    for trial in range(40):
        B, N = 1 + trial % 4, (16, 100, 512)[trial % 3]
        pts = torch.randn(B, N, 3, generator=g) * (0.01, 0.1, 1.0)[trial % 3]
        if trial % 5 == 0:
            pts = torch.round(pts * 10) / 10  # ties
        if trial % 7 == 0:
            pts[:, N // 2:] = pts[:, :1]  # duplicates
        if trial % 2:
            pts = pts.double()
        k = min(N, 3 + 11 * trial)
        fast, ref = ops._fps_cpu(pts, k), ops._fps_torch(pts, k)
        assert torch.equal(fast, ref), trial
    # the public function takes the fast path on the CPU and gives the same answer
    pts = torch.randn(2, 64, 3, generator=g)
    assert torch.equal(ops.farthest_point_sampling(pts, 20), ops._fps_torch(pts, 20))


def test_fps_rejects_bad_k(clouds):
    with pytest.raises(InvalidInputError):
        ops.farthest_point_sampling(clouds[0], 41)
    with pytest.raises(ShapeError):
        ops.farthest_point_sampling(torch.zeros(2, 5), 1)


def test_knn_matches_reference(clouds):
    a, b = clouds
    d, i = ops.knn(a, b, 5)
    dr, ir = ops.knn_reference(a, b, 5)
    assert torch.equal(i, ir)
    assert torch.allclose(d, dr, atol=1e-12)


@pytest.mark.parametrize("radius", [0.05, 0.2, 0.5])
def test_ball_query_matches_reference(clouds, radius):
    a, b = clouds
    assert torch.equal(ops.ball_query(b, a, radius, 8), ops.ball_query_reference(b, a, radius, 8))


def test_ball_query_more_samples_than_points():
    pts = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [5, 0, 0]]])
    assert ops.ball_query(pts[:, :1], pts, 0.5, 5).tolist() == [[[0, 1, 0, 0, 0]]]


def test_gather_and_interpolate_match_reference(clouds):
    a, b = clouds
    feats = torch.randn(3, 25, 4, dtype=torch.float64)
    idx = torch.randint(0, 25, (3, 7, 2))
    assert torch.equal(ops.gather_points(feats, idx), ops.gather_points_reference(feats, idx))
    assert torch.allclose(ops.three_nn_interpolate(a, b, feats),
                          ops.three_nn_interpolate_reference(a, b, feats), atol=1e-10)


def test_interpolation_from_given_neighbours_is_the_same(clouds):
    """The idx= form (the network fed its routing, docs/deploy.md) equals the search form."""
    a, b = clouds
    feats = torch.randn(3, 25, 4, dtype=torch.float64)
    _, idx = ops.knn(a, b, 3)
    assert torch.equal(ops.three_nn_interpolate(a, b, feats, idx=idx),
                       ops.three_nn_interpolate(a, b, feats))


def test_interpolation_is_exact_on_known_points(clouds):
    _, b = clouds
    feats = torch.randn(3, 25, 2, dtype=torch.float64)
    assert torch.allclose(ops.three_nn_interpolate(b, b, feats), feats, atol=1e-6)


def test_umeyama_batched_matches_numpy_reference():
    g = torch.Generator().manual_seed(1)
    src = torch.rand(4, 30, 3, generator=g, dtype=torch.float64) - 0.5
    R, t = random_rotation(4, g).double(), torch.randn(4, 3, generator=g, dtype=torch.float64)
    s = torch.tensor([0.1, 0.5, 1.0, 2.0], dtype=torch.float64)
    dst = s.view(-1, 1, 1) * src @ R.transpose(1, 2) + t.unsqueeze(1)
    dst = dst + 0.01 * torch.randn(dst.shape, generator=g, dtype=torch.float64)
    w = torch.rand(4, 30, generator=g, dtype=torch.float64)
    fit = umeyama_batched(src, dst, w)
    for b in range(4):
        ref = umeyama(src[b].numpy(), dst[b].numpy(), w[b].numpy())
        np.testing.assert_allclose(fit.R[b].numpy(), ref.R, atol=1e-8)
        np.testing.assert_allclose(fit.t[b].numpy(), ref.t, atol=1e-8)
        assert abs(float(fit.s[b]) - ref.s) < 1e-8


def test_rotation_6d_is_a_rotation():
    R = rotation_6d_to_matrix(torch.randn(10, 6))
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(10, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(10), atol=1e-5)


def test_sample_point_features_reads_pixels():
    S = 6
    fmap = torch.randn(2, 3, S, S)
    idx = torch.randint(0, S * S, (2, 10))
    out = sample_point_features(fmap, idx, S)
    exp = torch.stack([fmap[b].flatten(1)[:, idx[b]].T for b in range(2)])
    assert torch.allclose(out, exp, atol=1e-6)
    assert torch.allclose(sample_point_features(fmap, idx, S, mode="nearest"), exp)


def test_the_compiler_is_not_imported_to_run_a_model_but_fps_stays_eager_under_compile():
    """``torch.compiler.disable`` imports torch._dynamo (seconds at every start): the models
    must not need it; a compiled caller still gets the eager sampling's indices."""
    import subprocess
    import sys

    code = ("import sys, torch; from priorpose.models import PriorPoseNet; "
            "from priorpose.models.ops import farthest_point_sampling; "
            "farthest_point_sampling(torch.rand(1, 20, 3), 4); "
            "print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
    from priorpose.models import ops

    ops.exclude_from_compile()
    pts = torch.rand(2, 64, 3, generator=torch.Generator().manual_seed(0))
    compiled = torch.compile(lambda p: ops.farthest_point_sampling(p * 1.0, 9), backend="eager")
    assert torch.equal(compiled(pts), ops.farthest_point_sampling(pts, 9))
