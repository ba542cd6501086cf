"""The ICP refiner: recovers small perturbations, refuses bad ones, never raises."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from priorpose.backends.base import ObservationBatch
from priorpose.core import CameraIntrinsics, CategoryPrior, Detection, ObjectPose, RGBDFrame
from priorpose.core.pose import PoseStatus
from priorpose.core.prior import default_symmetry
from priorpose.core.reconstruction import Reconstruction
from priorpose.geometry import (
    closest_rotation_about_y,
    geodesic_angle_deg,
    rotation_about_axis,
    y_axis_angle_deg,
)
from priorpose.observation import ObjectObservation
from priorpose.plugin import BuildContext, Registry
from priorpose.refine import IcpRefiner, IcpRefinerConfig
from priorpose.refine.plugin import build_icp_refiner, priorpose_register_refiners
from priorpose.synth.meshes import generate_instance

INTR = CameraIntrinsics(300.0, 300.0, 31.5, 23.5, 64, 48)


def tabletop_rotation(yaw_rad: float, elevation_deg: float = 35.0) -> np.ndarray:
    """R (NOCS -> camera) of an upright object seen from ``elevation_deg`` above the table."""
    e = np.radians(elevation_deg)
    up = np.array([0.0, -np.cos(e), -np.sin(e)])  # world up in the OpenCV camera frame
    x = np.array([1.0, 0.0, 0.0])
    base = np.stack([x, up, np.cross(x, up)], 1)
    return base @ rotation_about_axis("y", yaw_rad)


def visible_points(category: str, seed: int, R: np.ndarray, t: np.ndarray, scale: float,
                   n: int = 1024, noise_m: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 3)`` camera-facing surface points of a posed instance, and its ``(P, 3)`` NOCS points."""
    rng = np.random.default_rng(seed)
    mesh = generate_instance(category, seed).mesh
    nocs = np.asarray(mesh.sample(20000, seed=seed))
    cam = scale * nocs @ R.T + t
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cam))
    _, keep = pcd.hidden_point_removal(np.zeros(3), 1000.0 * float(np.linalg.norm(t)))
    vis = cam[np.asarray(keep)]
    vis = vis[rng.choice(len(vis), n, replace=len(vis) < n)]
    model = nocs[rng.choice(len(nocs), 2048, replace=False)]
    return vis + rng.normal(0, noise_m, vis.shape), model


def make_batch(points: np.ndarray, category: str, prior_points: np.ndarray) -> ObservationBatch:
    frame = RGBDFrame(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32), INTR)
    n = len(points)
    obs = ObjectObservation(points.astype(np.float32), np.zeros((n, 2), np.int64),
                            np.zeros((8, 8, 3), np.uint8), np.zeros(n, np.int64),
                            np.array([0, 0, 8, 8]), n)
    prior = CategoryPrior(category, prior_points, default_symmetry(category))
    det = Detection(np.ones((48, 64), bool), category)
    return ObservationBatch(frame, [det], [obs], [category], [prior])


def scene(category: str = "mug", seed: int = 1, yaw: float = -0.6):
    R = tabletop_rotation(yaw)
    t = np.array([0.03, 0.04, 0.6])
    extents = generate_instance(category, seed).mesh.extents
    scale = 0.2
    size = scale * extents / np.linalg.norm(extents)
    pts, model = visible_points(category, seed, R, t, scale)
    gt = ObjectPose(category, R, t, size, reconstruction=Reconstruction(model, "test"))
    return gt, pts, model


def perturbed(gt: ObjectPose, deg: float = 8.0, dt: float = 0.015, ds: float = 1.1) -> ObjectPose:
    dR = rotation_about_axis(np.array([0.3, 1.0, 0.5]), np.radians(deg))
    direction = np.array([1.0, -0.5, 0.7]) / np.linalg.norm([1.0, -0.5, 0.7])
    return gt.replace(rotation=dR @ gt.rotation, translation=gt.translation + dt * direction,
                      size=gt.size * ds)


@pytest.mark.parametrize("method", ["both", "point_to_point"])
def test_small_perturbation_is_recovered(method):
    gt, pts, model = scene("mug")
    init = perturbed(gt)
    [out] = IcpRefiner(IcpRefinerConfig(method=method, rotation="auto", with_scale="auto")).refine(
        make_batch(pts, "mug", model), [init])
    info = out.extras["refine"]
    assert info["accepted"], info
    assert geodesic_angle_deg(out.rotation, gt.rotation) < 2.0
    assert np.linalg.norm(out.translation - gt.translation) < 0.003
    assert abs(out.scale / gt.scale - 1) < 0.03
    assert info["ms"] > 0
    assert out.reconstruction is init.reconstruction  # the reconstruction is kept


def test_an_older_backends_extras_model_points_is_read_as_the_reconstruction():
    """A plugin backend written before ``ObjectPose.reconstruction`` put its shape in
    ``extras["model_points"]``: the refiner reads it the same way, and refines the same."""
    gt, pts, model = scene("mug")
    typed = perturbed(gt)
    legacy = ObjectPose(typed.category, typed.rotation, typed.translation, typed.size,
                        extras={"model_points": model.tolist()})
    assert legacy.reconstruction is not None and legacy.reconstruction.source == "extras"
    np.testing.assert_array_equal(legacy.reconstruction.points_nocs, model)
    cfg = IcpRefinerConfig(rotation="auto", with_scale="auto")
    [a] = IcpRefiner(cfg).refine(make_batch(pts, "mug", model), [typed])
    [b] = IcpRefiner(cfg).refine(make_batch(pts, "mug", model), [legacy])
    assert a.extras["refine"]["rotation_mode"] == b.extras["refine"]["rotation_mode"] == "full"
    np.testing.assert_allclose(b.rotation, a.rotation, atol=1e-9)
    np.testing.assert_allclose(b.translation, a.translation, atol=1e-9)
    # a malformed entry is no reconstruction (it never was): the prior is used instead
    bad = ObjectPose("mug", typed.rotation, typed.translation, typed.size,
                     extras={"model_points": np.zeros((5, 2))})
    assert bad.reconstruction is None


def test_prior_fallback_scales_to_size():
    """Without a reconstruction the prior is stretched to the pose's size (here the exact shape,
    so the full update is asked for; the default restricts it against a prior)."""
    gt, pts, model = scene("mug")
    init = perturbed(gt, deg=5, dt=0.01, ds=1.05)
    init = init.replace(extras={}, reconstruction=None)
    refiner = IcpRefiner(IcpRefinerConfig(rotation="full", with_scale=True))
    [out] = refiner.refine(make_batch(pts, "mug", model), [init])
    assert out.extras["refine"]["accepted"], out.extras["refine"]
    assert geodesic_angle_deg(out.rotation, gt.rotation) < 2.0
    assert np.linalg.norm(out.translation - gt.translation) < 0.003


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_wildly_wrong_pose_is_rejected(axis):
    gt, pts, model = scene("mug")
    init = gt.replace(rotation=rotation_about_axis(axis, np.pi / 2) @ gt.rotation)
    [out] = IcpRefiner().refine(make_batch(pts, "mug", model), [init])
    assert not out.extras["refine"]["accepted"]
    assert out.extras["refine"]["reason"]
    assert np.array_equal(out.rotation, init.rotation)
    assert np.array_equal(out.translation, init.translation)
    assert np.array_equal(out.size, init.size)


def test_exact_pose_is_kept_unchanged():
    """Nothing to gain: the input pose is returned (no drift from re-registering)."""
    gt, pts, model = scene("mug")
    [out] = IcpRefiner().refine(make_batch(pts, "mug", model), [gt])
    if not out.extras["refine"]["accepted"]:
        assert np.array_equal(out.rotation, gt.rotation)
    assert geodesic_angle_deg(out.rotation, gt.rotation) < 1.0


def test_symmetric_category_keeps_rotation_about_y_closest_to_input():
    gt, pts, model = scene("can", seed=2)
    init = perturbed(gt, deg=6, dt=0.01, ds=1.0)
    [out] = IcpRefiner().refine(make_batch(pts, "can", model), [init])
    assert out.extras["refine"]["accepted"], out.extras["refine"]
    assert y_axis_angle_deg(out.rotation, gt.rotation) < 2.0
    # the representative about y is the one nearest the input rotation
    best = closest_rotation_about_y(out.rotation, init.rotation)
    assert np.allclose(best, out.rotation, atol=1e-6)


def test_closest_rotation_about_y_is_the_minimiser():
    R = tabletop_rotation(0.3) @ rotation_about_axis("x", 0.2)
    ref = tabletop_rotation(2.0)
    best = closest_rotation_about_y(R, ref)
    assert np.allclose(best[:, 1], R[:, 1])
    angles = [geodesic_angle_deg(ref, R @ rotation_about_axis("y", a))
              for a in np.linspace(0, 2 * np.pi, 721)]
    assert geodesic_angle_deg(ref, best) <= min(angles) + 1e-6


@pytest.mark.parametrize("case", ["five_points", "nan_points", "flat_patch", "failed_pose"])
def test_degenerate_inputs_return_the_input_pose(case):
    gt, pts, model = scene("mug")
    init = perturbed(gt)
    rng = np.random.default_rng(0)
    if case == "five_points":
        pts = pts[:5]
    elif case == "nan_points":
        pts = pts.copy()
        pts[: len(pts) - 10] = np.nan
    elif case == "flat_patch":
        uv = rng.uniform(-0.05, 0.05, (500, 2))
        pts = np.c_[uv, np.full(500, 0.6)]
    elif case == "failed_pose":
        init = ObjectPose.failure("mug", PoseStatus.BACKEND_FAILED, "no pose")
    [out] = IcpRefiner().refine(make_batch(pts, "mug", model), [init])
    info = out.extras["refine"]
    assert info["accepted"] is False and info["reason"]
    assert out.status is init.status
    assert np.array_equal(out.rotation, init.rotation)
    assert np.array_equal(out.translation, init.translation)
    assert np.array_equal(out.size, init.size)


def test_registered_through_the_hook_and_params_checked():
    reg = Registry("refiner")
    priorpose_register_refiners(registry=reg)
    assert "icp" in reg
    refiner = reg.build("icp", {"method": "point_to_plane", "robust_kernel": "huber"},
                        BuildContext())
    assert isinstance(refiner, IcpRefiner) and refiner.config.method == "point_to_plane"
    from priorpose.errors import ConfigError

    with pytest.raises(ConfigError, match="Valid"):
        reg.build("icp", {"metod": "both"}, BuildContext())
    with pytest.raises(ConfigError, match="point_to_plane"):
        reg.build("icp", {"method": "plane"}, BuildContext())


def test_factory_parameters_match_the_config():
    import dataclasses
    import inspect

    params = list(inspect.signature(build_icp_refiner).parameters.values())[1:]
    assert [p.name for p in params] == [f.name for f in dataclasses.fields(IcpRefinerConfig)]
    # one source of defaults: the registered refiner is the config's default refiner
    assert {p.name: p.default for p in params} == dataclasses.asdict(IcpRefinerConfig())
    built = build_icp_refiner(None, distances=[0.1, 0.05])
    assert built.config.distances == (0.1, 0.05) and built.config.rotation == "none"


def other_instance_points(category: str, seed: int) -> np.ndarray:
    """``(2048, 3)`` NOCS surface points of another instance: a prior that is not the shape."""
    return np.asarray(generate_instance(category, seed).mesh.sample(2048, seed=seed))


@pytest.mark.parametrize("category", ["bowl", "mug"])
def test_against_a_prior_the_y_axis_is_kept(category):
    """Default against a mismatched prior: the input's y axis (table normal) survives exactly."""
    gt, pts, _ = scene(category, seed=3)
    init = gt.replace(translation=gt.translation + np.array([0.008, -0.004, 0.006]),
                      reconstruction=None)
    [out] = IcpRefiner().refine(make_batch(pts, category, other_instance_points(category, 11)), [init])
    info = out.extras["refine"]
    assert info["rotation_mode"] == "none" and info["with_scale"] is False
    assert y_axis_angle_deg(out.rotation, init.rotation) < 1e-6
    if info["accepted"]:
        assert np.linalg.norm(out.translation - gt.translation) < np.linalg.norm(init.translation
                                                                                 - gt.translation)


def test_about_y_turns_only_about_the_input_y_axis():
    gt, pts, model = scene("mug")
    init = gt.replace(rotation=gt.rotation @ rotation_about_axis("y", np.radians(6)),
                      translation=gt.translation + np.array([0.005, 0.0, 0.004]))
    [out] = IcpRefiner(IcpRefinerConfig(rotation="about_y")).refine(
        make_batch(pts, "mug", model), [init])
    assert out.extras["refine"]["accepted"], out.extras["refine"]
    assert y_axis_angle_deg(out.rotation, init.rotation) < 1e-6
    assert geodesic_angle_deg(out.rotation, gt.rotation) < 2.0
    assert np.linalg.norm(out.translation - gt.translation) < 0.003


def test_prior_mismatch_tilt_is_not_accepted_by_default():
    """A bowl on its table, the prior another bowl: full ICP tilts it, the default does not."""
    gt, pts, _ = scene("bowl", seed=3)
    init = gt.replace(reconstruction=None)
    batch = make_batch(pts, "bowl", other_instance_points("bowl", 11))
    [full] = IcpRefiner(IcpRefinerConfig(rotation="full")).refine(batch, [init])
    [out] = IcpRefiner().refine(batch, [init])
    assert y_axis_angle_deg(out.rotation, gt.rotation) < 1e-6
    # what the default prevents (kept as a check that this case does exercise the tilt)
    assert not full.extras["refine"]["accepted"] or y_axis_angle_deg(full.rotation, gt.rotation) > 0.05


def test_fit_similarity_about_axis_is_the_constrained_minimiser():
    from priorpose.geometry import fit_similarity_about_axis, umeyama

    rng = np.random.default_rng(4)
    x = rng.normal(size=(50, 3))
    u = np.array([0.2, 1.0, -0.3])
    R = rotation_about_axis(u, 0.7) @ rotation_about_axis("x", 0.05)  # a small tilt off the axis
    y = 1.3 * x @ R.T + np.array([0.1, -0.2, 0.3]) + rng.normal(0, 0.01, x.shape)
    Q, c, d = fit_similarity_about_axis(x, y, u)
    assert np.allclose(Q @ (u / np.linalg.norm(u)), u / np.linalg.norm(u))

    def cost(Qa):  # best scale and translation for a fixed rotation
        xs, ys = x - x.mean(0), y - y.mean(0)
        ca = np.sum((xs @ Qa.T) * ys) / np.sum(xs**2)
        return np.sum((ca * xs @ Qa.T - ys) ** 2)

    assert cost(Q) <= min(cost(rotation_about_axis(u, a)) for a in np.linspace(-np.pi, np.pi, 1441)) + 1e-9
    assert np.sum((c * x @ Q.T + d - y) ** 2) == pytest.approx(cost(Q))
    # on an exact turn about the axis it agrees with the unconstrained fit
    y2 = 1.3 * x @ rotation_about_axis(u, 0.7).T + 0.5
    fit = umeyama(x, y2)
    Q2, c2, d2 = fit_similarity_about_axis(x, y2, u)
    assert np.allclose(Q2, fit.R) and c2 == pytest.approx(fit.s) and np.allclose(d2, fit.t)
    Qn, cn, _ = fit_similarity_about_axis(x, y2, None, with_scale=False)
    assert np.array_equal(Qn, np.eye(3)) and cn == 1.0


def test_default_moves_only_the_translation():
    gt, pts, model = scene("mug")
    init = perturbed(gt, deg=3, dt=0.01, ds=1.0)
    [out] = IcpRefiner().refine(make_batch(pts, "mug", model), [init])
    assert out.extras["refine"]["accepted"], out.extras["refine"]
    np.testing.assert_allclose(out.rotation, init.rotation, atol=1e-12)
    np.testing.assert_allclose(out.size, init.size, atol=1e-12)
    assert np.linalg.norm(out.translation - gt.translation) < np.linalg.norm(
        init.translation - gt.translation)
