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


def _python_files():
    """The library's, the plugins' and the examples' modules (not their tests)."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    for base in [root / "priorpose", root / "examples", *(root / "plugins").glob("*/*")]:
        for path in sorted(base.rglob("*.py")):
            if "tests" not in path.relative_to(root).parts:
                yield root, path


def test_no_module_outside_the_cli_imports_the_cli():
    """Layering: the CLI parses and prints; what it runs lives below it, so nothing but the
    CLI itself (and ``python -m priorpose``) may import ``priorpose.cli``."""
    import ast

    offenders, scanned = [], 0
    for root, path in _python_files():
        rel = path.relative_to(root).as_posix()
        if rel.startswith("priorpose/cli/") or rel == "priorpose/__main__.py":
            continue
        scanned += 1
        for node in ast.walk(ast.parse(path.read_text(), rel)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0
                     else [])
            offenders += [f"{rel}:{node.lineno} imports {n}" for n in names
                          if n == "priorpose.cli" or n.startswith("priorpose.cli.")]
    assert scanned > 100  # the scan saw the package
    assert not offenders, offenders


def test_the_symmetric_categories_are_listed_once():
    """The symmetry rule has one owner (``priorpose.core.symmetry``): no other module spells
    out the list of symmetric categories or re-codes the mug rule."""
    import re

    pattern = re.compile(r"""["']bottle["'],\s*["']bowl["'],\s*["']can["']\s*[)\]]""")
    hits = [path.relative_to(root).as_posix() for root, path in _python_files()
            if pattern.search(path.read_text())]
    assert hits == ["priorpose/core/symmetry.py"], hits


def test_the_mug_is_symmetric_only_with_its_handle_hidden():
    from priorpose.core import SYMMETRIC_CATEGORIES, default_symmetry, is_y_symmetric

    assert SYMMETRIC_CATEGORIES == ("bottle", "bowl", "can")
    assert all(default_symmetry(c).kind == "continuous_y" for c in SYMMETRIC_CATEGORIES)
    assert default_symmetry("mug").kind == "none"
    # the label flag is a bool, an int or a numpy integer; only "hidden" (0) counts
    for hidden in (False, 0, np.int32(0)):
        assert is_y_symmetric("mug", hidden)
    for visible in (True, 1, np.int32(1)):
        assert not is_y_symmetric("mug", visible)
    assert not is_y_symmetric("laptop", False) and is_y_symmetric("can", True)


def test_pose_error_is_one_measure_for_poses_and_sRT_matrices():
    """An ``ObjectPose`` and its ``to_sRT()`` (with its NOCS extents) give the same errors:
    the demo's and the benchmark's numbers are one function's."""
    from priorpose.core import pose_error

    rng = np.random.default_rng(3)
    for symmetric in (False, True):
        gt = ObjectPose("mug", rotation_about_axis(rng.normal(size=3), 1.1), [0.1, 0.0, 0.7],
                        [0.12, 0.09, 0.10])
        pred = ObjectPose("mug", gt.rotation @ rotation_about_axis("x", np.radians(12.0))
                          @ rotation_about_axis("y", np.radians(30.0)),
                          gt.translation + [0.0, 0.03, 0.04], gt.size * [1.1, 1.0, 0.9])
        e = pose_error(pred, gt, symmetric)
        m = pose_error(pred.to_sRT(), gt.to_sRT(), symmetric,
                       (pred.size / pred.scale, gt.size / gt.scale))
        np.testing.assert_allclose(m, e, rtol=1e-9, atol=1e-9)
        assert e.translation_cm == pytest.approx(5.0)
        assert e.size_rel == pytest.approx((0.1 + 0.0 + 0.1) / 3)
        # y-axis angle: the turn about y does not count, the 12 degree tilt does
        assert e.rotation_deg == pytest.approx(12.0 if symmetric else 32.24, abs=0.05)
    assert pose_error(pred.to_sRT(), gt.to_sRT(), False).size_rel is None


def test_sRT_round_trip_with_a_label_scale():
    """``to_sRT(scale)`` folds a NOCS label's own scale (not ``||size||``) into the block, and
    ``from_sRT`` reads a pose back from it."""
    R = rotation_about_axis("z", 0.4)
    pose = ObjectPose("camera", R, [0.0, 0.1, 0.9], [0.1, 0.08, 0.06])
    sRT = pose.to_sRT(scale=0.2)
    np.testing.assert_array_equal(sRT[:3, :3], 0.2 * R)
    np.testing.assert_array_equal(pose.sRT, pose.to_sRT())
    back = ObjectPose.from_sRT("camera", sRT, pose.size / 0.2)
    np.testing.assert_allclose(back.rotation, R, atol=1e-12)
    np.testing.assert_allclose(back.size, pose.size, atol=1e-12)
    np.testing.assert_allclose(back.translation, pose.translation)
