"""Each convention of docs/conventions.md, pinned."""

import numpy as np
import pytest

from priorpose import CameraIntrinsics, ObjectPose
from priorpose.geometry import rotation_about_axis
from tests.conftest import SHARED_DATA


def test_camera_frame_is_opencv():
    K = CameraIntrinsics.camera25()
    # x right -> larger u; y down -> larger v; z forward -> positive depth in front
    uv = K.project(np.array([[0.1, 0.0, 1.0], [0.0, 0.1, 1.0]]))
    assert uv[0, 0] > K.cx and uv[0, 1] == pytest.approx(K.cy)
    assert uv[1, 1] > K.cy and uv[1, 0] == pytest.approx(K.cx)


def test_pose_maps_nocs_to_camera_with_norm_of_size():
    R = rotation_about_axis("x", 0.3)
    s = np.array([0.1, 0.2, 0.2])
    pose = ObjectPose("can", R, np.array([0.0, 0.1, 0.8]), s)
    p = np.array([0.2, -0.1, 0.3])
    expected = np.linalg.norm(s) * R @ p + pose.translation  # column-vector form
    np.testing.assert_allclose(pose.nocs_to_cam(p[None])[0], expected)
    np.testing.assert_allclose((pose.sRT @ np.r_[p, 1])[:3], expected)
    # columns of R are the canonical axes in the camera frame
    np.testing.assert_allclose(pose.nocs_to_cam(np.array([[0, 1.0, 0]]))[0] - pose.translation,
                               np.linalg.norm(s) * R[:, 1])


def test_box_corners_are_tight_box_of_size():
    pose = ObjectPose("bowl", np.eye(3), np.zeros(3), np.array([0.3, 0.1, 0.2]))
    c = pose.box_corners_cam()
    np.testing.assert_allclose(c.max(0) - c.min(0), [0.3, 0.1, 0.2])
    np.testing.assert_allclose(c[0], [-0.15, -0.05, -0.1])
    np.testing.assert_allclose(c[4], [0.15, -0.05, -0.1])  # x is the slowest bit


def test_nocs_frame_matches_reference_mean_shapes():
    """y up and mug handle along +x, read off the reference priors."""
    path = SHARED_DATA / "nocs_mean_shapes.npy"
    if not path.is_file():
        pytest.skip(f"reference mean shapes not found at {path}")
    shapes = np.load(path)
    ext = shapes.max(1) - shapes.min(1)
    bottle, mug = shapes[0], shapes[5]
    assert ext[0, 1] > 2 * ext[0, 0]  # bottle tall along y
    assert np.linalg.norm(ext, axis=1) == pytest.approx(np.ones(6), abs=0.2)  # diagonal ~1
    # mug handle: the body is symmetric about y except the handle, which sticks out along +x
    assert mug[:, 0].max() > -mug[:, 0].min() + 0.05
    assert np.abs(bottle.max(0) + bottle.min(0)).max() < 0.02  # box-centred


def test_inference_does_not_import_the_training_loop():
    """Loading the shipped network reads weights through ``priorpose.train.checkpoint``; the
    trainer, DDP helpers and the training data pipeline stay unimported."""
    import subprocess
    import sys

    code = ("import sys\nfrom priorpose import PoseEstimator\n"
            "PoseEstimator.from_config('priorpose')\n"
            "print(sorted(m for m in sys.modules if m.startswith(('priorpose.train.', "
            "'priorpose.cli', 'priorpose.experiments'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "['priorpose.train.checkpoint']", out
