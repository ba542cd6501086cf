"""Geometry of the grasp templates and the camera-to-world transform (pure numpy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from priorpose.core import NOCS_CATEGORIES, ObjectPose
from priorpose.errors import InvalidInputError, UnknownCategoryError
from priorpose.grasp import (
    MAX_UPWARD,
    GraspCandidate,
    Gripper,
    grasp_candidates,
    template_grasps,
    to_world,
)

SIZES = {
    "bottle": [0.06, 0.2, 0.06], "can": [0.066, 0.12, 0.066], "bowl": [0.16, 0.07, 0.16],
    "mug": [0.1, 0.09, 0.065], "laptop": [0.3, 0.22, 0.34], "camera": [0.08, 0.09, 0.13],
}


def _pose(category: str, seed: int = 0) -> ObjectPose:
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    return ObjectPose(category, R, rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.8],
                      np.array(SIZES[category]))


@pytest.mark.parametrize("category", NOCS_CATEGORIES)
def test_candidates_inside_box_fit_gripper_and_are_frames(category: str) -> None:
    gripper = Gripper.panda()
    pose = _pose(category, seed=3)
    cands = grasp_candidates(pose, gripper)
    assert cands, f"no candidate for {category}"
    for c in cands:
        T = c.T_cam_from_grasp
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(c.approach, R[:, 2])  # approach = grasp z
        p_obj = pose.rotation.T @ (c.position - pose.translation)
        assert np.all(np.abs(p_obj) <= pose.size / 2 + 1e-9), (c.label, p_obj)
        assert 0 < c.width <= gripper.max_width - 2 * gripper.clearance
        assert c.frame == "cam" and c.category == category
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)


@pytest.mark.parametrize("category", ["bottle", "can"])
def test_side_rings_evenly_spaced_about_object_y(category: str) -> None:
    pose = _pose(category, seed=5)
    y_obj = pose.rotation[:, 1]
    cands = [c for c in grasp_candidates(pose, Gripper.panda()) if abs(c.approach @ y_obj) < 1e-9]
    heights = {round(float((c.position - pose.translation) @ y_obj), 9) for c in cands}
    assert len(heights) == 2
    for h in heights:
        ring = [c for c in cands if abs((c.position - pose.translation) @ y_obj - h) < 1e-9]
        assert len(ring) == 12
        for c in ring:  # on the axis, closing across the body
            off = c.position - pose.translation
            np.testing.assert_allclose(off - (off @ y_obj) * y_obj, 0, atol=1e-12)
            assert abs(c.closing_axis @ y_obj) < 1e-9
            assert c.width == pytest.approx(SIZES[category][0])
        # azimuths of the gripper side, in the object's x-z plane
        az = np.sort([np.arctan2(-(c.approach @ pose.rotation[:, 2]),
                                 -(c.approach @ pose.rotation[:, 0])) for c in ring])
        np.testing.assert_allclose(np.diff(az), 2 * np.pi / 12, atol=1e-9)


def test_mug_handle_from_canonical_x_and_body_grasps_avoid_it() -> None:
    pose = _pose("mug", seed=1)
    x_obj = pose.rotation[:, 0]
    cands = grasp_candidates(pose, Gripper.panda())
    handle = [c for c in cands if c.label == "handle"]
    body = [c for c in cands if c.label == "side"]
    assert handle and body
    for c in handle:
        assert (c.position - pose.translation) @ x_obj > SIZES["mug"][0] / 2 - 0.04
    for c in body:  # neither finger sits on the handle (+x) side
        for sign in (-1, 1):
            assert sign * c.closing_axis @ x_obj < np.cos(np.radians(25)) + 1e-9


def test_bowl_rim_ring_and_width_filter() -> None:
    pose = _pose("bowl")
    cands = grasp_candidates(pose, Gripper.panda())
    assert len(cands) == 12 and {c.label for c in cands} == {"rim"}
    np.testing.assert_allclose([c.approach @ pose.rotation[:, 1] for c in cands], -1.0)
    narrow = Gripper(max_width=0.05)
    assert all(c.width <= 0.04 for c in grasp_candidates(_pose("can"), narrow))
    assert grasp_candidates(_pose("can"), narrow) == []  # a 66 mm can does not fit


def test_table_filter_rejects_upward_approaches() -> None:
    pose = _pose("bottle", seed=2)
    up = pose.rotation[:, 1]  # upright object: table normal = object y
    kept = grasp_candidates(pose, Gripper.panda(), table_normal_cam=up)
    assert kept and all(c.approach @ up <= MAX_UPWARD + 1e-9 for c in kept)
    # a table "above" the object (normal pointing along -y): tilted-down grasps now move up
    flipped = grasp_candidates(pose, Gripper.panda(), table_normal_cam=-up)
    assert len(flipped) <= len(kept)
    assert all(c.approach @ -up <= MAX_UPWARD + 1e-9 for c in flipped)
    # an estimate whose up axis is off by 0.5 degrees keeps every side grasp of the true pose
    # (with no tolerance, half the horizontal ring tilted upwards and was dropped)
    tilt = Rotation.from_rotvec(np.radians(0.5) * pose.rotation[:, 0]).as_matrix()
    tilted = pose.replace(rotation=tilt @ pose.rotation)
    assert len(grasp_candidates(tilted, Gripper.panda(), table_normal_cam=up)) == len(kept)
    assert len(grasp_candidates(tilted, Gripper.panda(), table_normal_cam=up,
                                max_upward=0.0)) < len(kept)
    with pytest.raises(InvalidInputError):
        grasp_candidates(pose, Gripper.panda(), table_normal_cam=np.zeros(3))


def test_to_world_composes_extrinsics() -> None:
    pose = _pose("can", seed=4)
    cands = grasp_candidates(pose, Gripper.panda())
    T_wc = np.eye(4)
    T_wc[:3, :3] = Rotation.from_euler("xyz", [2.0, -0.3, 0.7]).as_matrix()
    T_wc[:3, 3] = [0.9, -0.1, 0.6]
    world = to_world(cands, T_wc)
    for c, w in zip(cands, world):
        np.testing.assert_allclose(w.T_cam_from_grasp, T_wc @ c.T_cam_from_grasp)
        np.testing.assert_allclose(w.approach, T_wc[:3, :3] @ c.approach)
        assert w.frame == "world" and w.width == c.width and w.label == c.label
    with pytest.raises(InvalidInputError):
        to_world(world, T_wc)
    with pytest.raises(InvalidInputError):
        to_world(cands, np.diag([1.0, 1.0, 2.0, 1.0]))


def test_flip_and_pregrasp() -> None:
    c = grasp_candidates(_pose("can"), Gripper.panda())[0]
    f = c.flipped()
    np.testing.assert_allclose(f.approach, c.approach)
    np.testing.assert_allclose(f.closing_axis, -c.closing_axis)
    np.testing.assert_allclose(f.position, c.position)
    np.testing.assert_allclose(c.pregrasp(0.1)[:3, 3], c.position - 0.1 * c.approach)


def test_errors() -> None:
    with pytest.raises(UnknownCategoryError, match="bottle"):
        template_grasps("teapot", np.ones(3) * 0.1, Gripper.panda())
    with pytest.raises(InvalidInputError):
        grasp_candidates(ObjectPose.failure("can", "empty_mask", "no pixels"), Gripper.panda())
    with pytest.raises(InvalidInputError):
        Gripper(max_width=0.0)
    with pytest.raises(InvalidInputError):
        GraspCandidate(np.eye(4), 0.01, np.array([1.0, 0, 0]))
