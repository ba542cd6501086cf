"""Results pickles (round trip, refusal of unsafe ones), converters, reports and the CLI."""

import argparse
import json
import os
import pickle

import numpy as np
import pytest
from test_eval_helpers import BASE_R, BASE_T, record, rot, srt

from priorpose.cli.eval_cmd import register
from priorpose.core import ObjectPose
from priorpose.errors import UnsafePickleError
from priorpose.eval import (
    EvalRecord,
    box_corners,
    evaluate,
    read_results,
    write_report,
    write_results,
)


def _records():
    gt = srt(BASE_R, BASE_T, 0.2)
    pred = srt(BASE_R @ rot("z", 7), BASE_T + [0.03, 0, 0], 0.2)
    return [record("a", [(3, gt)], [(3, pred, 0.9)]), record("b", [(6, gt)], [(6, gt, 0.4)], [0])]


def test_pickle_round_trip_gives_identical_metrics(tmp_path):
    recs = _records()
    write_results(recs, tmp_path)
    back = read_results(tmp_path)
    assert [r.image_id for r in back] == ["results_a", "results_b"]
    np.testing.assert_array_equal(back[1].gt_handle_visible, [0])
    np.testing.assert_array_equal(evaluate(back).pose_ap, evaluate(recs).pose_ap)


def test_peer_format_list_pickle_without_handle_visibility(tmp_path):
    d = {"gt_class_ids": np.array([1]), "gt_RTs": np.eye(4)[None], "gt_scales": np.ones((1, 3)),
         "pred_class_ids": np.array([1]), "pred_RTs": np.eye(4)[None],
         "pred_scales": np.ones((1, 3)), "pred_scores": np.array([0.5], np.float32),
         "pred_bboxes": np.zeros((1, 4))}
    with open(tmp_path / "results_x.pkl", "wb") as f:
        pickle.dump([d, d], f)
    recs = read_results(tmp_path / "results_x.pkl")
    assert len(recs) == 2 and recs[0].gt_handle_visible.tolist() == [1]
    assert recs[0].pred_scores.dtype == np.float32  # dtypes kept as the official code sees them


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_malicious_pickle_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "results_evil.pkl"
    p.write_bytes(pickle.dumps({"gt_class_ids": _Evil()}))
    with pytest.raises(UnsafePickleError, match="results_evil.pkl"):
        read_results(tmp_path)


def test_from_poses_uses_nocs_extents_and_same_box():
    pose = ObjectPose("laptop", BASE_R, BASE_T, np.array([0.3, 0.1, 0.2]), score=0.7)
    rec = EvalRecord.from_poses("p", [pose], [pose])
    np.testing.assert_allclose(rec.gt_scales[0], pose.size / pose.scale)
    a = np.sort(box_corners(rec.pred_sRT[0], rec.pred_scales[0]), axis=0)
    np.testing.assert_allclose(a, np.sort(pose.box_corners_cam(), axis=0), atol=1e-12)
    assert evaluate([rec]).headline("laptop")["5deg2cm"] == pytest.approx(100.0)


def test_report_and_cli(tmp_path, capsys):
    write_results(_records(), tmp_path / "res")
    paths = write_report(evaluate(read_results(tmp_path / "res")), tmp_path / "rep")
    assert all(p.is_file() for p in paths.values())
    m = json.loads(paths["metrics"].read_text())
    assert m["per_class"]["camera"]["10deg5cm"] == pytest.approx(100.0)
    assert len(m["curves"]["iou_ap"]["mean"]) == 101
    assert paths["objects"].read_text().splitlines()[0].startswith("image,class")

    parser = argparse.ArgumentParser(prog="priorpose")
    register(parser.add_subparsers())
    args = parser.parse_args(["eval", "--results", str(tmp_path / "res"), "--iou", "exact",
                              "--out", str(tmp_path / "cli")])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "exact" in out and "camera" in out
    assert (tmp_path / "cli" / "curves.png").is_file()


def test_present_class_mean_beside_the_official_mean(tmp_path):
    """A subset of the categories (here camera and mug): the official mean averages over all
    six (absent classes count 0), the present mean over the two; both are in the table and
    in metrics.json."""
    from priorpose.eval import format_table, metrics_dict

    result = evaluate(_records())
    assert result.present_categories == ("camera", "mug")
    present = result.present_mean()
    for name, v in present.items():
        assert v == pytest.approx(np.mean([result.headline(c)[name] for c in ("camera", "mug")]))
    assert present["10deg5cm"] == pytest.approx(100.0)
    assert result.headline()["10deg5cm"] == pytest.approx(100.0 * 2 / 6)
    table = format_table(result, "masks: ground truth")
    lines = table.splitlines()
    assert lines[0] == "masks: ground truth"
    row_all = next(x for x in lines if x.startswith("mean (all 6)"))
    row_present = next(x for x in lines if x.startswith("mean (2 with GT)"))
    assert row_all.split()[-2] == "33.3" and row_present.split()[-2] == "100.0"
    m = metrics_dict(result)
    assert m["present_classes"] == ["camera", "mug"]
    assert m["mAP_present_classes"]["10deg5cm"] == pytest.approx(100.0)
    paths = write_report(result, tmp_path / "rep", evaluate(_records(), iou="exact"),
                         {"masks": {"kind": "ground truth"}}, "masks: ground truth")
    saved = json.loads(paths["metrics"].read_text())
    assert saved["masks"] == {"kind": "ground truth"}
    assert saved["iou_exact"]["mAP_present_classes"]["10deg5cm"] == pytest.approx(100.0)
    assert paths["table"].read_text().startswith("masks: ground truth\n")


def test_cli_results_report_which_masks(tmp_path, capsys):
    from priorpose.cli import main

    write_results(_records(), tmp_path / "res")
    assert main(["eval", "--results", str(tmp_path / "res"), "--out", str(tmp_path / "r")]) == 0
    assert capsys.readouterr().out.startswith(f"masks: as in the results files ({tmp_path / 'res'})")
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["masks"] == {"kind": "as in the results files", "source": str(tmp_path / "res")}
