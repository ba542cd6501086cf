import numpy as np
import pytest

from priorpose import (
    CameraIntrinsics,
    CategoryPrior,
    Detection,
    InvalidInputError,
    ObjectPose,
    PoseStatus,
    RGBDFrame,
    ShapeError,
    Symmetry,
)
from priorpose.errors import UnknownCategoryError
from priorpose.geometry import rotation_about_axis


def test_intrinsics_presets_and_matrix():
    K = CameraIntrinsics.real275()
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (
        591.0125, 590.16775, 322.525, 244.11084, 640, 480)
    assert CameraIntrinsics.camera25().K[0, 2] == 319.5
    K2 = CameraIntrinsics.from_matrix(K.K, 640, 480)
    assert K2 == K
    with pytest.raises(InvalidInputError):
        CameraIntrinsics.from_matrix(np.eye(3) * [[1, 1, 0]], 640, 480)
    with pytest.raises(InvalidInputError):
        CameraIntrinsics(-1, 1, 0, 0, 10, 10)


def test_intrinsics_project_backproject_roundtrip(tmp_path):
    K = CameraIntrinsics.camera25()
    p = np.array([[0.1, -0.05, 0.7], [0.0, 0.0, 1.0]])
    uv = K.project(p)
    np.testing.assert_allclose(uv[1], [K.cx, K.cy])
    back = K.backproject(uv[:, 0], uv[:, 1], p[:, 2])
    np.testing.assert_allclose(back, p, atol=1e-12)
    K.save(tmp_path / "k.json")
    assert CameraIntrinsics.load(tmp_path / "k.json") == K


def test_frame_validation(small_camera):
    c = np.zeros((120, 160, 3), np.uint8)
    d = np.ones((120, 160), np.float32)
    f = RGBDFrame(c, d, small_camera)
    assert f.valid_depth.all()
    with pytest.raises(ShapeError, match="depth"):
        RGBDFrame(c, np.ones((100, 160), np.float32), small_camera)
    with pytest.raises(InvalidInputError, match="uint8"):
        RGBDFrame(c.astype(np.float32), d, small_camera)
    with pytest.raises(InvalidInputError, match="millimetres"):
        RGBDFrame(c, d * 800, small_camera)
    with pytest.raises(InvalidInputError, match="depth_scale"):
        RGBDFrame(c, (d * 800).astype(np.uint16), small_camera)
    with pytest.raises(InvalidInputError, match="intrinsics"):
        RGBDFrame(c, d, CameraIntrinsics.camera25())
    d2 = d.copy()
    d2[0, 0] = np.nan
    assert not RGBDFrame(c, d2, small_camera).valid_depth[0, 0]


def test_frame_from_files_mm_png(tmp_path, small_camera):
    from PIL import Image

    depth_mm = np.full((120, 160), 750, np.uint16)
    Image.fromarray(depth_mm).save(tmp_path / "d.png")
    Image.fromarray(np.zeros((120, 160, 3), np.uint8)).save(tmp_path / "c.png")
    f = RGBDFrame.from_files(tmp_path / "c.png", tmp_path / "d.png", small_camera)
    np.testing.assert_allclose(f.depth, 0.75)
    # NOCS 3-channel encoded depth: OpenCV BGR channel 1 = high byte, channel 2 = low byte.
    enc = np.zeros((120, 160, 3), np.uint8)
    enc[..., 1], enc[..., 0] = 750 // 256, 750 % 256  # RGB order: G high, R low
    Image.fromarray(enc).save(tmp_path / "enc.png")
    f2 = RGBDFrame.from_files(tmp_path / "c.png", tmp_path / "enc.png", small_camera)
    np.testing.assert_allclose(f2.depth, 0.75)
    with pytest.raises(InvalidInputError, match="not found"):
        RGBDFrame.from_files(tmp_path / "x.png", tmp_path / "d.png", small_camera)


def test_detection():
    m = np.zeros((4, 5), bool)
    m[1:3, 2:4] = True
    d = Detection(m, "mug", 0.9)
    np.testing.assert_array_equal(d.bbox(), [2, 1, 3, 2])
    assert Detection(m.astype(np.uint8)).mask.dtype == bool
    with pytest.raises(InvalidInputError):
        Detection(m.astype(np.uint8) * 7)
    with pytest.raises(InvalidInputError):
        Detection(m, "mug", 1.5)
    assert d.with_category("can").category == "can"


def test_pose_convention_and_helpers():
    R = rotation_about_axis("z", np.pi / 2)
    pose = ObjectPose("mug", R, np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.4, 0.0]))
    assert pose.scale == pytest.approx(0.5)
    # p_cam = ||s|| R p_nocs + t
    p = pose.nocs_to_cam(np.array([[1.0, 0, 0]]))
    np.testing.assert_allclose(p, [[0, 0.5, 1.0]], atol=1e-12)
    np.testing.assert_allclose(pose.cam_to_nocs(p), [[1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(pose.sRT[:3, :3], 0.5 * R)
    np.testing.assert_allclose(pose.T_cam_from_obj[:3, 3], [0, 0, 1])
    c = pose.box_corners_cam()
    assert c.shape == (8, 3)
    # corner 7 = (+, +, +) * size/2 rotated: x->y, y->-x
    np.testing.assert_allclose(c[7], [-0.2, 0.15, 1.0], atol=1e-12)
    with pytest.raises(InvalidInputError, match="rotation"):
        ObjectPose("mug", np.diag([1.0, 1, -1]), np.zeros(3), np.ones(3))
    # the rule: np.allclose(R^T R, I, atol=1e-4) and det R > 0, finite, size >= 0
    ObjectPose("mug", np.diag([1.0 + 4e-5, 1, 1]), np.zeros(3), np.ones(3))  # 8e-5: within
    with pytest.raises(InvalidInputError, match="proper rotation"):
        ObjectPose("mug", np.diag([1.0 + 1e-4, 1, 1]), np.zeros(3), np.ones(3))  # 2e-4: not
    shear = np.eye(3)
    shear[0, 1] = 2e-4  # off the diagonal: R^T R - I is 2e-4
    with pytest.raises(InvalidInputError, match="proper rotation"):
        ObjectPose("mug", shear, np.zeros(3), np.ones(3))
    with pytest.raises(InvalidInputError, match="finite"):
        ObjectPose("mug", np.eye(3), [0.0, np.nan, 1.0], np.ones(3))
    with pytest.raises(InvalidInputError, match="non-negative"):
        ObjectPose("mug", np.eye(3), np.zeros(3), [0.1, -0.1, 0.1])
    f = ObjectPose.failure("mug", PoseStatus.TOO_FEW_POINTS, "3 points")
    assert not f.ok and f.to_dict()["status"] == "too_few_points"


def test_prior_io_and_symmetry(tmp_path):
    pts = np.random.default_rng(0).normal(size=(64, 3))
    p = CategoryPrior("can", pts, Symmetry("continuous_y"), "test")
    p.save(tmp_path / "can.npz")
    q = CategoryPrior.load(tmp_path / "can.npz")
    np.testing.assert_allclose(q.points, pts.astype(np.float32))
    assert q.symmetry.kind == "continuous_y" and q.provenance == "test"
    G = q.symmetry.group(8)
    assert G.shape == (8, 3, 3)
    np.testing.assert_allclose(G[:, :, 1], np.tile([0, 1, 0], (8, 1)), atol=1e-12)
    assert CategoryPrior.load_all(tmp_path)["can"].points.shape == (64, 3)
    assert p.resampled(16).shape == (16, 3) and p.resampled(100).shape == (100, 3)
    assert p.resampled(16) is p.resampled(16) and not p.resampled(16).flags.writeable  # cached
    stacked = np.random.default_rng(1).normal(size=(6, 32, 3))
    np.save(tmp_path / "mean.npy", stacked)
    mug = CategoryPrior.load(tmp_path / "mean.npy", "mug")
    np.testing.assert_allclose(mug.points, stacked[5].astype(np.float32))
    assert set(CategoryPrior.load_all(tmp_path / "mean.npy")) == {
        "bottle", "bowl", "camera", "can", "laptop", "mug"}
    with pytest.raises(UnknownCategoryError, match="Available"):
        CategoryPrior.load(tmp_path / "mean.npy", "teapot")
    with pytest.raises(InvalidInputError, match="kind"):
        Symmetry("spherical")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="not found"):
        CategoryPrior.load(tmp_path / "nope.npz")
