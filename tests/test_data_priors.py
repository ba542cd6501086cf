import argparse
from pathlib import Path

import numpy as np
import pytest
import trimesh

from priorpose.core.prior import DEFAULT_PRIOR_DIR, NOCS_CATEGORIES, CategoryPrior
from priorpose.priors.builder import chamfer_distance, gaussian_prior, mean_shape

NOCS_MEAN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "nocs_mean_shapes.npy"


def test_chamfer_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(20, 3)), rng.normal(size=(30, 3))
    d = ((a[:, None] - b[None]) ** 2).sum(-1)
    assert np.isclose(chamfer_distance(a, b), d.min(1).mean() + d.min(0).mean())


def test_mean_shape_beats_every_single_instance():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(256, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True) * 4
    insts = [base * np.array([1 + 0.3 * k, 1, 1 - 0.2 * k]) for k in range(-1, 2)]
    m = mean_shape(insts, n_points=128, iterations=60, seed=0)
    assert m.shape == (128, 3) and m.dtype == np.float32
    cost = np.mean([chamfer_distance(m, x) for x in insts])
    for x in insts:
        assert cost < np.mean([chamfer_distance(x, y) for y in insts])


def test_gaussian_prior_is_seeded_and_fits_moments():
    rng = np.random.default_rng(0)
    p = CategoryPrior("mug", rng.normal(size=(2000, 3)) * [0.3, 0.2, 0.1] + [0.1, 0, 0])
    g1, g2, g3 = gaussian_prior(p, 4000, 5), gaussian_prior(p, 4000, 5), gaussian_prior(p, 4000, 6)
    np.testing.assert_array_equal(g1.points, g2.points)
    assert not np.array_equal(g1.points, g3.points)
    np.testing.assert_allclose(np.cov(g1.points.T), np.cov(p.points.T), atol=0.01)
    np.testing.assert_allclose(g1.points.mean(0), p.points.mean(0), atol=0.02)


def test_cli_build_from_z_up_mesh_files(tmp_path):
    pytest.importorskip("priorpose.synth")
    from priorpose.cli import prior_cmd

    for k in range(3):  # boxes, tall along z in the file: after --up z they are tall along y
        trimesh.creation.box(extents=[0.2 + 0.02 * k, 0.25, 0.8]).export(tmp_path / f"b{k}.ply")
    parser = argparse.ArgumentParser()
    prior_cmd.register(parser.add_subparsers())
    out = tmp_path / "box.npz"
    args = parser.parse_args(["prior", "build", "--meshes", str(tmp_path), "--category", "can",
                              "--points", "128", "--up", "z", "--iterations", "20",
                              "--out", str(out)])
    assert args.func(args) == 0
    prior = CategoryPrior.load(out)
    ext = prior.points.max(0) - prior.points.min(0)
    assert prior.category == "can" and prior.symmetry.kind == "continuous_y"
    assert ext[1] > 2.5 * ext[0] and abs(np.linalg.norm(ext) - 1) < 0.1
    g_out = tmp_path / "g.npz"
    args = parser.parse_args(["prior", "gaussian", "--prior", str(out), "--out", str(g_out)])
    assert args.func(args) == 0 and CategoryPrior.load(g_out).points.shape == (1024, 3)


@pytest.mark.skipif(not any(DEFAULT_PRIOR_DIR.glob("*.npz")), reason="default priors not built")
def test_shipped_priors_are_canonical():
    priors = CategoryPrior.load_all(DEFAULT_PRIOR_DIR)
    assert sorted(priors) == sorted(NOCS_CATEGORIES)
    for c, p in priors.items():
        assert p.points.shape == (1024, 3)
        assert abs(np.linalg.norm(p.points.max(0) - p.points.min(0)) - 1) < 0.1, c
    if NOCS_MEAN.is_file():
        ref = CategoryPrior.load_all(NOCS_MEAN)
        for c in NOCS_CATEGORIES:  # measured 0.0007-0.0087, see docs/datasets.md
            d = {k: chamfer_distance(priors[c].points, r.points) for k, r in ref.items()}
            assert d[c] < 0.02, (c, d)
