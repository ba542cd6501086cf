"""The table plane refitted from a prediction agrees with the RANSAC search and is refused
when the prediction is far off; a plane moved with its points keeps their heights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from priorpose import CameraIntrinsics
from priorpose.refine.support_plane import (
    SupportPlane,
    estimate_support_plane,
    refit_plane,
    refit_support_plane,
)
from priorpose.synth import DepthNoise, render_scene, sample_scene

CAM = CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240)


@pytest.fixture(scope="module")
def view():
    r = render_scene(sample_scene(3, CAM, split="test", n_objects=3, n_distractors=0),
                     DepthNoise(), nthreads=1)
    obj = max((o for o in r.objects if not o.is_distractor), key=lambda o: o.n_pixels)
    mask = r.instance_mask == obj.instance_id
    v, u = np.nonzero(mask & r.frame.valid_depth)
    pts = CAM.backproject(u, v, r.frame.depth[v, u])
    # the true table: world z = 0 in this camera
    T_cw = r.scene.T_cam_from_world
    normal = T_cw[:3, :3] @ np.array([0.0, 0.0, 1.0])
    true = SupportPlane(normal, float(-normal @ T_cw[:3, 3]), 1.0)
    return r.frame, mask, pts, true


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b), -1.0, 1.0))))


def test_refit_from_a_nearby_prediction_finds_the_table(view):
    frame, mask, pts, true = view
    searched = estimate_support_plane(frame, mask, pts)
    assert searched is not None and _angle_deg(searched.normal, true.normal) < 1.0
    off = Rotation.from_rotvec([0.0, 0.0, np.radians(2.0)]).as_matrix()
    predicted = true.moved(off, np.array([0.0, 0.0, 0.004]))  # 2 deg and 4 mm off
    refit = refit_support_plane(frame, mask, pts, predicted)
    assert refit is not None
    assert _angle_deg(refit.normal, true.normal) < 1.0
    assert refit.normal @ true.normal > 0  # oriented towards the camera, as the search's
    centre = np.median(pts, axis=0)
    assert abs(refit.height(centre[None])[0] - true.height(centre[None])[0]) < 0.003


def test_refit_refuses_a_far_prediction(view):
    frame, mask, pts, true = view
    tilted = Rotation.from_rotvec([np.radians(25.0), 0.0, 0.0]).as_matrix()
    assert refit_support_plane(frame, mask, pts, true.moved(tilted, np.zeros(3))) is None
    lifted = SupportPlane(true.normal, true.offset - 0.05, 1.0)  # 5 cm above the table
    assert refit_support_plane(frame, mask, pts, lifted) is None


def test_a_moved_plane_keeps_the_heights_of_moved_points():
    rng = np.random.default_rng(0)
    plane = SupportPlane(np.array([0.0, 0.6, 0.8]), 0.3, 1.0)
    R = Rotation.random(random_state=1).as_matrix()
    t = rng.normal(size=3)
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(plane.moved(R, t).height(p @ R.T + t), plane.height(p),
                               atol=1e-12)


def test_refit_is_not_tilted_by_another_objects_foot_near_the_table():
    """The refit's widest band (2 cm about the prediction) holds the table and the lowest 2 cm
    of a neighbour's side: the first pass takes the plane most of the band holds (RANSAC), so
    the neighbour's foot does not tilt the table (a least-squares pass on the band did, by
    several degrees on a val can whose own foot was hidden, which tilted with it; session 16)."""
    rng = np.random.default_rng(3)
    # the table z = 0 seen from 0.6 m (plane normal towards the camera at z = +0.6)
    xy = rng.uniform(-0.15, 0.15, size=(1500, 2))
    table = np.c_[xy, rng.normal(0.0, 0.001, size=1500)]
    # a neighbour's side wall x = 0.05..0.15, y = 0.06, up to 2 cm above the table
    wall = np.c_[rng.uniform(0.05, 0.15, 900), np.full(900, 0.06), rng.uniform(0.0, 0.02, 900)]
    pts = np.r_[table, wall] + np.array([0.0, 0.0, -0.6])  # the camera at the origin
    true = SupportPlane(np.array([0.0, 0.0, 1.0]), 0.6, 1.0)
    predicted = SupportPlane(true.normal, true.offset - 0.006, 1.0)  # 6 mm off
    fit = refit_plane(pts, predicted, 0.003)
    assert fit is not None
    assert _angle_deg(fit.normal, true.normal) < 0.5  # least squares on the band: 1.0 deg
    assert abs(fit.offset - true.offset) < 0.001
    # a tilted prediction (the camera's motion mispredicted) is still brought onto the table
    tilted = true.moved(Rotation.from_rotvec([np.radians(6.0), 0.0, 0.0]).as_matrix(),
                        np.zeros(3))
    fit = refit_plane(pts, tilted, 0.003)
    assert fit is not None and _angle_deg(fit.normal, true.normal) < 0.5
    # where the neighbour's side outnumbers the table in the band, the plane most of it holds
    # is that side, turned 90° from the prediction: the pass falls back to least squares
    few = np.r_[table[:600], wall] + np.array([0.0, 0.0, -0.6])
    fit = refit_plane(few, predicted, 0.003)
    assert fit is not None and _angle_deg(fit.normal, true.normal) < 5.0
