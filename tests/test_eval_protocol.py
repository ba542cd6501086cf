"""The NOCS protocol end to end, on scenes whose mAP is computed by hand."""

import numpy as np
import pytest
from test_eval_helpers import BASE_R, BASE_T, record, rot, srt

from priorpose.core import NOCS_CATEGORIES
from priorpose.errors import InvalidInputError
from priorpose.eval import EvalRecord, evaluate

BOTTLE, BOWL, CAMERA, CAN, LAPTOP, MUG = range(1, 7)
GT = srt(BASE_R, BASE_T, 0.2)
SMALL = dict(iou_thresholds=[0.1, 0.25, 0.5, 0.62, 0.625, 0.75])


def test_perfect_predictions_score_100_everywhere():
    recs = [
        record(f"im{i}", [(c, srt(BASE_R @ rot("y", 10 * c), BASE_T + [0.3 * c, 0, 0], 0.2))
                          for c in range(1, 7)],
               [(c, srt(BASE_R @ rot("y", 10 * c), BASE_T + [0.3 * c, 0, 0], 0.2), 0.5 + 0.05 * c)
                for c in range(1, 7)])
        for i in range(2)
    ]
    res = evaluate(recs)
    for cat, m in res.per_class().items():
        assert all(v == pytest.approx(100.0) for v in m.values()), (cat, m)
    assert res.n_gt == {c: 2 for c in NOCS_CATEGORIES}


def test_known_perturbation_lands_in_expected_bins():
    # camera rotated 7 deg about z and moved 3 cm: passes 10deg5cm only
    pred = srt(BASE_R @ rot("z", 7), BASE_T + [0.03, 0, 0], 0.2)
    res = evaluate([record("a", [(CAMERA, GT)], [(CAMERA, pred, 0.9)])])
    m = res.headline("camera")
    assert m["IoU25"] == pytest.approx(100.0)
    assert (m["5deg2cm"], m["5deg5cm"], m["10deg2cm"], m["10deg5cm"]) == (0.0, 0.0, 0.0, 100.0)
    assert res.pose_map(8, 3.5, "camera") == 1.0
    assert res.pose_map(6, 3.5, "camera") == 0.0
    assert res.pose_map(8, 2.5, "camera") == 0.0
    row = res.objects[0]
    assert row.rot_error_deg == pytest.approx(7.0, abs=1e-6)
    assert row.trans_error_cm == pytest.approx(3.0, abs=1e-6)
    assert row.size_error_rel == pytest.approx(0.0, abs=1e-9)
    # classes without anything score 0 (official: empty recall/precision -> 0), mean = 100/6
    assert res.headline()["10deg5cm"] == pytest.approx(100 / 6)


@pytest.mark.parametrize("cls", [BOTTLE, BOWL, CAN])
def test_rotation_about_y_is_free_for_symmetric_classes_not_for_camera(cls):
    pred = srt(BASE_R @ rot("y", 36), BASE_T, 0.2)
    sym = evaluate([record("a", [(cls, GT)], [(cls, pred, 1.0)])])
    assert all(v == pytest.approx(100.0) for v in sym.headline(NOCS_CATEGORIES[cls - 1]).values())
    cam = evaluate([record("a", [(CAMERA, GT)], [(CAMERA, pred, 1.0)])]).headline("camera")
    assert cam["10deg5cm"] == 0.0
    assert cam["IoU75"] < 100.0


def test_mug_symmetric_only_when_handle_hidden():
    pred = srt(BASE_R @ rot("y", 36), BASE_T, 0.2)
    visible = evaluate([record("a", [(MUG, GT)], [(MUG, pred, 1.0)], handle=[1])])
    hidden = evaluate([record("a", [(MUG, GT)], [(MUG, pred, 1.0)], handle=[0])])
    assert visible.headline("mug")["10deg5cm"] == 0.0
    assert hidden.headline("mug")["10deg5cm"] == pytest.approx(100.0)
    assert hidden.headline("mug")["IoU75"] == pytest.approx(100.0)
    assert visible.headline("mug")["IoU75"] < 100.0


def test_false_positive_and_missed_object():
    # image 1: perfect TP (0.9) + far FP (0.8); image 2: GT missed.
    # IoU AP: precisions [1, .5], recalls [.5, .5], n_gt 2 -> AP = .5 * 1 = 0.5.
    # Pose AP only sees the GT matched at IoU 0.1 and the pred matched there -> 1.0.
    far = srt(BASE_R, BASE_T + [1.0, 0, 0], 0.2)
    recs = [record("1", [(CAMERA, GT)], [(CAMERA, GT, 0.9), (CAMERA, far, 0.8)]),
            record("2", [(CAMERA, GT)], [])]
    res = evaluate(recs)
    assert res.iou_map(0.5, "camera") == pytest.approx(0.5)
    assert res.pose_map(5, 2, "camera") == pytest.approx(1.0)
    missed = [o for o in res.objects if o.pred_index == -1]
    assert [(o.image_id, o.gt_index) for o in missed] == [("2", 0)]


def test_fp_ranked_first_lowers_ap():
    # FP 0.9 then TP 0.8, one GT: precisions [0, .5], recalls [0, 1] -> AP 0.5
    far = srt(BASE_R, BASE_T + [1.0, 0, 0], 0.2)
    res = evaluate([record("1", [(CAMERA, GT)], [(CAMERA, far, 0.9), (CAMERA, GT, 0.8)])])
    assert res.iou_map(0.5, "camera") == pytest.approx(0.5)


def test_duplicate_detection_is_a_false_positive():
    res = evaluate([record("1", [(LAPTOP, GT)], [(LAPTOP, GT, 0.9), (LAPTOP, GT, 0.8)])])
    # TP then FP: precisions [1, .5], recalls [1, 1] -> AP 1.0; the duplicate has no match
    assert res.iou_map(0.5, "laptop") == pytest.approx(1.0)
    assert sorted(o.gt_index for o in res.objects) == [-1, 0]


def test_iou_match_is_strictly_above_threshold_and_variant_changes_it():
    # unit cubes offset by half a side: official IoU 0.625 exactly, exact 1/3
    one = np.ones(3)
    a, b = srt(np.eye(3), [0, 0, 2]), srt(np.eye(3), [0.5, 0, 2])
    rec = EvalRecord("x", [LAPTOP], a[None], one[None], [1], [LAPTOP], b[None], one[None], [1.0])
    off = evaluate([rec], **SMALL)
    assert off.iou_map(0.62, "laptop") == 1.0
    assert off.iou_map(0.625, "laptop") == 0.0  # equal is not a match
    ex = evaluate([rec], iou="exact", **SMALL)
    assert ex.iou_map(0.25, "laptop") == 1.0
    assert ex.iou_map(0.5, "laptop") == 0.0


def test_class_without_gt_is_reported_not_a_crash():
    with pytest.warns(RuntimeWarning, match="bowl"):
        res = evaluate([record("1", [(CAMERA, GT)], [(CAMERA, GT, 1.0), (BOWL, GT, 0.5)])])
    assert np.isnan(res.iou_map(0.5, "bowl"))  # official: 0/0 recall -> NaN
    assert np.isnan(res.iou_map(0.5))  # and the official mean inherits it
    assert res.n_gt["bowl"] == 0 and res.n_pred["bowl"] == 1
    assert any("bowl" in w for w in res.warnings)


def test_bad_homogeneous_row_is_refused():
    bad = GT.copy()
    bad[3, 3] = 2.0
    with pytest.raises(InvalidInputError, match="bottom row"):
        record("1", [(CAMERA, bad)], [])


def test_pose_threshold_must_be_on_the_grid():
    with pytest.raises(InvalidInputError, match="iou_pose_threshold"):
        evaluate([], iou_thresholds=[0.5])


def test_size_error_of_a_scaled_prediction():
    pred = srt(BASE_R, BASE_T, 0.22)  # 10 % larger than the GT's scale 0.2
    res = evaluate([record("a", [(CAMERA, GT)], [(CAMERA, pred, 0.9)])])
    assert res.objects[0].size_error_rel == pytest.approx(0.1)


def test_a_class_table_of_other_categories():
    # two own categories: "flask" symmetric-free, "can" (a NOCS name) keeps its y symmetry
    table = ("flask", "can")
    gt = [(1, GT), (2, srt(BASE_R, BASE_T + [0.4, 0, 0], 0.2))]
    pred = [(1, GT, 0.9), (2, srt(BASE_R @ rot("y", 40), BASE_T + [0.4, 0, 0], 0.2), 0.8)]
    res = evaluate([record("a", gt, pred)], categories=table, **SMALL)
    assert res.categories == table and set(res.per_class()) == {"flask", "can", "mean"}
    assert res.iou_ap.shape[0] == 3 and res.n_gt == {"flask": 1, "can": 1}
    assert res.pose_map(5, 2, "can") == 1.0  # 40 deg about y is free for a can
    rotated = [(1, srt(BASE_R @ rot("y", 40), BASE_T, 0.2), 0.9), pred[1]]
    assert evaluate([record("a", gt, rotated)], categories=table, **SMALL).pose_map(
        5, 2, "flask") == 0.0
    with pytest.raises(InvalidInputError, match="Valid"):
        res.iou_map(0.5, "mug")
    with pytest.raises(InvalidInputError, match="unique"):
        evaluate([], categories=("a", "a"))
