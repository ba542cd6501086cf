"""3D box IoU (official quirk and exact) and pose errors, against hand-computed values."""

import numpy as np
import pytest
from test_eval_helpers import BASE_R, BASE_T, EXT, rot, srt

from priorpose.errors import InvalidInputError
from priorpose.eval import box_corners, box_iou, pose_error, symmetric_box_iou


def test_corners_follow_official_order_and_homogeneous_division():
    c = box_corners(srt(np.eye(3), [0, 0, 2]), np.array([1.0, 2.0, 4.0]))
    assert c[0].tolist() == [0.5, 1.0, 4.0]
    assert c[1].tolist() == [0.5, 1.0, 0.0]
    assert c[2].tolist() == [-0.5, 1.0, 4.0]
    assert c[7].tolist() == [-0.5, -1.0, 0.0]
    T = srt(np.eye(3), [0, 0, 2]) * 2  # bottom row [0, 0, 0, 2]: divided out
    np.testing.assert_allclose(box_corners(T, np.array([1.0, 2.0, 4.0])), c)


def test_half_side_offset_exact_one_third_official_five_eighths():
    # unit cubes centred at (0,0,2) and (0.5,0,2). Exact: inter 0.5, union 1.5 -> 1/3.
    # Official: per-corner max/min over (x, y, z); by hand the "volumes" are
    # 2*1*3*2*3*2*3*2 = 432 and 2*1*2.5*1.5*3*2*3*2 = 270, the overlap is the second -> 0.625.
    a, b = srt(np.eye(3), [0, 0, 2]), srt(np.eye(3), [0.5, 0, 2])
    one = np.ones(3)
    assert box_iou(a, b, one, one, iou="exact") == pytest.approx(1 / 3, abs=1e-12)
    assert box_iou(a, b, one, one, iou="official") == pytest.approx(0.625, abs=1e-12)


def test_identical_boxes_are_one_in_both_variants():
    T = srt(BASE_R, BASE_T, 0.2)
    for v in ("official", "exact"):
        assert box_iou(T, T, EXT, EXT, iou=v) == pytest.approx(1.0)


def test_unknown_variant_is_refused():
    with pytest.raises(InvalidInputError, match="official"):
        box_iou(np.eye(4), np.eye(4), np.ones(3), np.ones(3), iou="oriented")


def test_symmetric_iou_undoes_rotation_of_the_prediction_about_its_y():
    gt = srt(BASE_R, BASE_T, 0.2)
    pred = srt(BASE_R @ rot("y", 36), BASE_T, 0.2)  # 36 deg = 2 of the 20 steps
    assert box_iou(pred, gt, EXT, EXT) < 0.9
    assert symmetric_box_iou(pred, gt, EXT, EXT) == pytest.approx(1.0, abs=1e-9)


def test_pose_error_geodesic_and_y_axis():
    gt = srt(BASE_R, BASE_T, 0.3)
    pred = srt(BASE_R @ rot("y", 40) @ rot("x", 7), BASE_T + [0.03, 0, 0.04], 0.3)
    deg, cm, _ = pose_error(pred, gt, symmetric=True)
    assert deg == pytest.approx(7.0, abs=1e-9)  # only the tilt of y counts
    assert cm == pytest.approx(5.0, abs=1e-9)
    deg_full, _, _ = pose_error(srt(BASE_R @ rot("y", 40), BASE_T, 0.3), gt, symmetric=False)
    assert deg_full == pytest.approx(40.0, abs=1e-9)
