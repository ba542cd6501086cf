import numpy as np
import pytest

from priorpose.core import CameraIntrinsics
from priorpose.errors import ShapeError
from priorpose.geometry import (
    farthest_point_sampling,
    geodesic_angle_deg,
    random_rotation,
    rotation_about_axis,
    umeyama,
    y_axis_angle_deg,
)
from priorpose.observation import extract_observation, square_crop_window


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    R, t, s = random_rotation(rng), rng.normal(size=3), 0.37
    src = rng.normal(size=(50, 3))
    dst = s * src @ R.T + t
    fit = umeyama(src, dst)
    np.testing.assert_allclose(fit.R, R, atol=1e-9)
    np.testing.assert_allclose(fit.t, t, atol=1e-9)
    assert fit.s == pytest.approx(s)
    np.testing.assert_allclose(fit.apply(src), dst, atol=1e-9)
    # a reflection in the data still gives a proper rotation
    fit2 = umeyama(src, src * [1, 1, -1])
    assert np.linalg.det(fit2.R) == pytest.approx(1.0)
    with pytest.raises(ShapeError):
        umeyama(src, dst[:10])


def test_rotation_errors():
    Ry = rotation_about_axis("y", np.radians(30))
    Rx = rotation_about_axis("x", np.radians(30))
    assert geodesic_angle_deg(np.eye(3), Ry) == pytest.approx(30)
    assert y_axis_angle_deg(np.eye(3), Ry) == pytest.approx(0, abs=1e-6)
    assert y_axis_angle_deg(np.eye(3), Rx) == pytest.approx(30)


def test_fps_spreads_points():
    pts = np.concatenate([np.zeros((100, 3)), np.eye(3)])
    idx = farthest_point_sampling(pts, 4, seed=None)
    assert set(idx[1:]) == {100, 101, 102}
    with pytest.raises(ValueError):
        farthest_point_sampling(pts, 0)


def test_observation_points_and_crop_indices():
    K = CameraIntrinsics(100, 100, 49.5, 39.5, 100, 80)
    depth = np.zeros((80, 100), np.float32)
    mask = np.zeros((80, 100), bool)
    mask[30:50, 40:70] = True
    depth[mask] = 0.5
    color = np.zeros((80, 100, 3), np.uint8)
    color[..., 0] = np.arange(100)[None, :]  # red encodes the column
    obs = extract_observation(color, depth, K, mask, n_points=200, crop_size=40)
    assert obs is not None and obs.n_valid == 600
    assert len(np.unique(obs.pixels, axis=0)) == 200  # without replacement when enough
    np.testing.assert_allclose(obs.points[:, 2], 0.5)
    u, v = obs.pixels.T
    np.testing.assert_allclose(obs.points[:, 0], (u - K.cx) * 0.5 / K.fx, atol=1e-6)
    # the crop pixel of each point shows (about) the same image column
    crop_cols = obs.crop.reshape(-1, 3)[obs.crop_index, 0].astype(int)
    assert np.abs(crop_cols - u).max() <= 2
    x1, y1, x2, y2 = square_crop_window(mask)
    assert x2 - x1 == y2 - y1 == 40 and x1 <= 40 and x2 >= 70
    few = np.zeros_like(mask)
    few[0, :5] = True
    depth[few] = 1.0
    assert extract_observation(color, depth, K, few, min_points=10) is None
    o2 = extract_observation(color, depth, K, few, n_points=16, min_points=5)
    assert o2 is not None and o2.points.shape == (16, 3) and o2.n_valid == 5


def test_observation_reads_the_masks_box_as_the_whole_image():
    """The points, pixels and crop equal those of a whole-image read (np.nonzero over the
    full frame), for masks at the image border, in several pieces, with missing depth."""
    rng = np.random.default_rng(3)
    K = CameraIntrinsics(100, 100, 49.5, 39.5, 100, 80)
    depth = rng.uniform(0.4, 0.9, (80, 100)).astype(np.float32)
    depth[rng.random((80, 100)) < 0.1] = 0.0
    depth[rng.random((80, 100)) < 0.05] = np.nan
    color = rng.integers(0, 255, (80, 100, 3), dtype=np.uint8)
    masks = [np.zeros((80, 100), bool) for _ in range(3)]
    masks[0][0:25, 70:100] = True  # the top-right corner
    masks[1][50:80, 0:12] = True
    masks[1][10:20, 40:60] = True  # two pieces
    masks[2][rng.random((80, 100)) < 0.02] = True  # scattered pixels
    for mask in masks:
        obs = extract_observation(color, depth, K, mask, n_points=64, crop_size=32)
        vs, us = np.nonzero(mask & np.isfinite(depth) & (depth > 0))
        pick = np.random.default_rng(0).choice(vs.size, 64, replace=False)
        assert obs.n_valid == vs.size
        np.testing.assert_array_equal(obs.pixels, np.stack([us[pick], vs[pick]], -1))
        np.testing.assert_array_equal(
            obs.points, K.backproject(us[pick], vs[pick], depth[vs[pick], us[pick]])
            .astype(np.float32))
        ys, xs = np.nonzero(mask)
        x1, y1, x2, y2 = square_crop_window(mask)
        assert x1 <= xs.min() and y1 <= ys.min() or x2 - x1 == 80  # capped at the image side
    assert extract_observation(color, depth, K, np.zeros((80, 100), bool)) is None
    with pytest.raises(ValueError, match="at least one True pixel"):
        square_crop_window(np.zeros((80, 100), bool))


def test_outlier_removal_drops_background_bleed_and_keeps_the_object():
    K = CameraIntrinsics(100, 100, 49.5, 39.5, 100, 80)
    depth = np.full((80, 100), 0.9, np.float32)  # background 40 cm behind the object
    obj = np.zeros((80, 100), bool)
    obj[30:50, 40:70] = True
    depth[obj] = 0.5
    bled = np.zeros_like(obj)
    bled[27:53, 37:73] = True  # a mask dilated by 3 px onto the background
    color = np.zeros((80, 100, 3), np.uint8)
    raw = extract_observation(color, depth, K, bled, n_points=300, crop_size=40)
    clean = extract_observation(color, depth, K, bled, n_points=300, crop_size=40,
                                outlier_factor=3.0)
    assert raw is not None and clean is not None
    assert (raw.points[:, 2] > 0.8).any() and raw.n_valid == bled.sum()
    np.testing.assert_allclose(clean.points[:, 2], 0.5)
    assert clean.n_valid == obj.sum()
    # an exact mask loses nothing
    exact = extract_observation(color, depth, K, obj, n_points=300, crop_size=40,
                                outlier_factor=3.0)
    assert exact is not None and exact.n_valid == obj.sum()


def test_ransac_plane_finds_the_table_among_outliers_whatever_the_chunking():
    from priorpose.geometry.plane import fit_plane_ransac

    rng = np.random.default_rng(5)
    n_table = 1200
    table = np.c_[rng.uniform(-0.3, 0.3, (n_table, 2)), 0.1 + rng.normal(0, 0.001, n_table)]
    clutter = rng.uniform([-0.3, -0.3, 0.1], [0.3, 0.3, 0.4], (800, 3))
    pts = np.concatenate([table, clutter])[rng.permutation(2000)]
    is_table = np.abs(pts[:, 2] - 0.1) < 0.004
    fits = [fit_plane_ransac(pts, 0.004, 200, np.random.default_rng(1), chunk=c,
                             max_score_points=m) for c, m in ((64, 5000), (7, 5000), (200, 5000))]
    fit = fits[0]
    normal = fit.normal * np.sign(fit.normal[2])
    assert np.degrees(np.arccos(min(1.0, normal[2]))) < 0.5
    assert abs(-fit.offset * np.sign(fit.normal[2]) - 0.1) < 0.001
    assert (fit.inliers == is_table).mean() > 0.99
    for other in fits[1:]:  # the chunk size only changes how the scores are computed
        np.testing.assert_array_equal(other.normal, fit.normal)
        np.testing.assert_array_equal(other.inliers, fit.inliers)
