import pickle

import numpy as np
import pytest
from PIL import Image
from test_data_helpers import patch_scene

from priorpose.core.camera import CameraIntrinsics
from priorpose.data import nocs_format as nf
from priorpose.data import safe_pickle
from priorpose.errors import ConfigError, DatasetError


def _check_round_trip(rendered, fr):
    np.testing.assert_array_equal(fr.instance_mask, rendered.instance_mask)
    np.testing.assert_array_equal(fr.frame.color, rendered.frame.color)
    d0, d1 = rendered.frame.depth, fr.frame.depth
    assert np.all(np.abs(np.nan_to_num(d0) - d1) <= 0.001 + 1e-6)
    bg = rendered.instance_mask == 255
    assert np.all(np.isnan(fr.nocs_map[bg]))
    assert np.nanmax(np.abs(fr.nocs_map[~bg] - rendered.nocs_map[~bg])) <= 1 / 255
    gt = {o.instance_id: o for o in rendered.objects}
    present = set(np.unique(rendered.instance_mask).tolist())
    labeled = fr.labeled_objects
    assert {o.instance_id for o in labeled} == {
        i for i, o in gt.items() if not o.is_distractor and i in present}
    for o in labeled:
        g = gt[o.instance_id]
        np.testing.assert_allclose(o.rotation, g.rotation, atol=1e-6)
        np.testing.assert_allclose(o.translation, g.translation, atol=1e-6)
        np.testing.assert_allclose(o.size, g.size, rtol=1e-5)
        np.testing.assert_allclose(o.scale, g.scale, rtol=1e-6)
        assert o.category == g.category and o.model_id == g.model_id
        assert o.handle_visible == g.handle_visible
        np.testing.assert_allclose(o.model_points, g.model_points, atol=1e-7)
    n_distractors = sum(o.is_distractor for o in rendered.objects)
    assert sum(o.is_distractor for o in fr.objects) == n_distractors


def test_write_read_round_trip_hand_made(tmp_path):
    rendered = patch_scene()
    label = nf.write_frame(tmp_path / "test", "00000/0000", rendered)
    assert label.name == "0000_label.pkl"
    refs = nf.list_frames(tmp_path)
    assert len(refs) == 1 and refs[0].subset == "test"
    assert refs[0].intrinsics == rendered.frame.intrinsics
    _check_round_trip(rendered, nf.read_frame(refs[0]))
    # no temp files left
    assert not [p for p in tmp_path.rglob("*.tmp")]


def test_write_read_round_trip_rendered(tmp_path):
    synth = pytest.importorskip("priorpose.synth.render")
    scene_mod = pytest.importorskip("priorpose.synth.scene")
    cam = CameraIntrinsics.camera25()
    rendered = synth.render_scene(scene_mod.sample_scene(3, cam, split="test"))
    nf.write_frame(tmp_path / "test", "00000/0000", rendered)
    _check_round_trip(rendered, nf.read_frame(nf.list_frames(tmp_path)[0]))


def _real_like(tmp_path, encoded_depth=False):
    """A REAL275-layout frame written with the public conventions (3-channel mask, BGR)."""
    rendered = patch_scene(CameraIntrinsics(80.0, 80.0, 47.5, 35.5, 96, 72))
    d = tmp_path / "Real" / "test" / "scene_1"
    d.mkdir(parents=True)
    Image.fromarray(rendered.frame.color).save(d / "0000_color.png")
    mm = np.rint(rendered.frame.depth * 1000).astype(np.uint16)
    if encoded_depth:  # as cv2 writes BGR: channel1 = high byte, channel2 = low byte
        bgr = np.zeros(mm.shape + (3,), np.uint8)
        bgr[..., 1], bgr[..., 2] = mm // 256, mm % 256
        bgr[mm == 0, 1], bgr[mm == 0, 2] = 32001 // 256, 32001 % 256
        Image.fromarray(bgr[..., ::-1].copy()).save(d / "0000_depth.png")
    else:
        Image.fromarray(mm).save(d / "0000_depth.png")
    m3 = np.repeat(rendered.instance_mask[..., None], 3, 2)
    m3[..., 1:] = 0  # only BGR channel 2 (red) carries ids
    Image.fromarray(m3).save(d / "0000_mask.png")
    Image.fromarray(nf.encode_nocs_map(rendered.nocs_map)).save(d / "0000_coord.png")
    (d / "0000_meta.txt").write_text("1 6 mug_0_0\n2 2 bowl_0_1\n9 0 distractor_box\n")
    return rendered, d


def test_public_layout_real_intrinsics_encoded_depth_and_no_label(tmp_path):
    rendered, d = _real_like(tmp_path, encoded_depth=True)
    refs = nf.list_frames(tmp_path, subset="Real/test")
    assert len(refs) == 1 and refs[0].intrinsics == CameraIntrinsics.real275() is not None
    ref = nf.FrameRef(refs[0].prefix, refs[0].subset, rendered.frame.intrinsics,
                      refs[0].depth_path)
    fr = nf.read_frame(ref)
    np.testing.assert_array_equal(fr.instance_mask, rendered.instance_mask)
    assert np.all(np.abs(fr.frame.depth - rendered.frame.depth) <= 0.0006)
    assert [o.has_pose for o in fr.objects] == [False, False, False]
    assert [o.category for o in fr.objects] == ["mug", "bowl", None]
    fit = nf.read_frame(ref, fit_missing_poses=True)
    for o, g in zip(fit.objects[:2], rendered.objects[:2]):
        assert o.pose_source == "coord_fit"
        np.testing.assert_allclose(o.translation, g.translation, atol=3e-3)
        np.testing.assert_allclose(o.rotation, g.rotation, atol=0.03)
    rep = nf.scan([ref])
    assert rep.n_objects == 2 and rep.n_objects_usable == 0
    assert rep.skipped["object without pose or size"] == 2


def test_spd_test_label_and_models_and_detections(tmp_path):
    rendered, d = _real_like(tmp_path)
    objs = rendered.objects[:2]
    label = {
        "class_ids": [6, 2], "bboxes": np.zeros((2, 4), np.int32),
        "scales": np.array([o.scale for o in objs], np.float32),
        "rotations": np.array([o.rotation for o in objs], np.float32),
        "translations": np.array([o.translation for o in objs], np.float32),
        "instance_ids": [1, 2], "model_list": [o.model_id for o in objs],
        "size": np.array([o.size / o.scale for o in objs]),
        "handle_visibility": np.array([0, 1]),
    }
    (d / "0000_label.pkl").write_bytes(pickle.dumps(label, protocol=2))
    (tmp_path / "obj_models").mkdir()
    safe_pickle.dump({o.model_id: o.model_points for o in objs}, tmp_path / "obj_models" /
                     "real_test.pkl")
    res = tmp_path / "results" / "real_test"
    res.mkdir(parents=True)
    masks = np.stack([rendered.instance_mask == 1, rendered.instance_mask == 2], -1)
    safe_pickle.dump({"class_ids": np.array([6, 2]), "scores": np.array([0.9, 0.8]),
                      "masks": masks, "rois": np.zeros((2, 4))},
                     res / "results_test_scene_1_0000.pkl")
    ref = nf.list_frames(tmp_path, intrinsics=rendered.frame.intrinsics, results_dir=res)[0]
    fr = nf.read_frame(ref)
    assert [o.handle_visible for o in fr.labeled_objects] == [False, True]
    np.testing.assert_allclose(fr.labeled_objects[0].size, objs[0].size, rtol=1e-5)
    np.testing.assert_allclose(fr.labeled_objects[1].model_points, objs[1].model_points)
    assert [(x.category, x.score) for x in fr.detections] == [("mug", 0.9), ("bowl", 0.8)]
    np.testing.assert_array_equal(fr.detections[0].mask, masks[..., 0])


def test_errors_name_the_file(tmp_path):
    rendered, d = _real_like(tmp_path)
    cam = rendered.frame.intrinsics
    ref = nf.list_frames(tmp_path, intrinsics=cam)[0]
    (d / "0000_coord.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="0000_coord.png"):
        nf.read_frame(ref)
    (d / "0000_coord.png").unlink()
    assert nf.read_frame(ref).nocs_map is None
    (d / "0000_meta.txt").write_text("1 6\n")
    with pytest.raises(DatasetError, match="0000_meta.txt"):
        nf.read_frame(ref)
    (d / "0000_mask.png").unlink()
    with pytest.raises(DatasetError, match="0000_mask.png.*instance mask"):
        nf.read_frame(ref)
    with pytest.raises(DatasetError, match="not a folder"):
        nf.list_frames(tmp_path / "missing")
    rep = nf.scan([ref])
    assert rep.skipped["frame unreadable"] == 1


def test_unknown_camera_is_an_error(tmp_path):
    d = tmp_path / "x" / "00000"
    d.mkdir(parents=True)
    (d / "0000_color.png").write_bytes(b"")
    (d / "0000_meta.txt").write_text("")
    with pytest.raises(DatasetError, match="intrinsics"):
        nf.list_frames(tmp_path)


def test_from_files_reads_camera_encoded_depth_with_missing_values(tmp_path):
    """A CAMERA25 ``_depth.png`` (3 channels, 32001 = missing) read by predict's reader."""
    from PIL import Image

    from priorpose.core import CameraIntrinsics
    from priorpose.core.frame import RGBDFrame

    mm = np.full((12, 16), 700, np.uint32)
    mm[:3, :4] = 32001  # the renderer's "no depth"
    enc = np.zeros((12, 16, 3), np.uint8)  # RGB as PIL reads it: R low byte, G high byte
    enc[..., 0], enc[..., 1] = mm % 256, mm // 256
    Image.fromarray(enc).save(tmp_path / "0000_depth.png")
    Image.fromarray(np.zeros((12, 16, 3), np.uint8)).save(tmp_path / "0000_color.png")
    K = CameraIntrinsics(20.0, 20.0, 8.0, 6.0, 16, 12)
    fr = RGBDFrame.from_files(tmp_path / "0000_color.png", tmp_path / "0000_depth.png", K)
    assert np.isclose(np.nanmax(fr.depth), 0.7)
    assert not fr.valid_depth[:3, :4].any() and fr.valid_depth[3:, 4:].all()
    np.testing.assert_array_equal(nf.decode_depth(np.asarray(Image.open(tmp_path / "0000_depth.png"))),
                                  np.where(mm == 32001, 0, mm))


def _spd_label(objs, with_size: bool) -> dict:
    """A label as SPD's preprocessing writes it: train labels without ``size``."""
    label = {
        "class_ids": [6, 2][:len(objs)], "bboxes": np.zeros((len(objs), 4), np.int32),
        "scales": np.array([o.scale for o in objs], np.float32),
        "rotations": np.array([o.rotation for o in objs], np.float32),
        "translations": np.array([o.translation for o in objs], np.float32),
        "instance_ids": [1, 2][:len(objs)], "model_list": [o.model_id for o in objs],
    }
    if with_size:
        label["size"] = np.array([o.size / o.scale for o in objs])
        label["handle_visibility"] = np.ones(len(objs))
    return label


def test_spd_train_labels_without_size_take_it_from_the_models(tmp_path):
    """Real/train labels have no ``size``: training indexes them without attaching models,
    and must still see every object (it skipped them all as unlabelled)."""
    from priorpose.data.samples import ObjectSampleDataset

    rendered, d = _real_like(tmp_path)
    train = tmp_path / "Real" / "train" / "scene_1"
    train.parent.mkdir(parents=True)
    d.rename(train)
    objs = rendered.objects[:2]
    (train / "0000_label.pkl").write_bytes(pickle.dumps(_spd_label(objs, False), protocol=2))
    (tmp_path / "obj_models").mkdir()
    safe_pickle.dump({o.model_id: o.model_points for o in objs}, tmp_path / "obj_models" /
                     "real_train.pkl")
    rendered.frame.intrinsics.save(tmp_path / "intrinsics.json")
    ref = nf.list_frames(tmp_path)[0]
    fr = nf.read_frame(ref, with_models=False, with_coord=False)
    assert [o.has_pose for o in fr.labeled_objects] == [True, True]
    assert all(o.model_points is None for o in fr.labeled_objects)
    for o, gt in zip(fr.labeled_objects, objs):
        np.testing.assert_allclose(o.size, gt.size, rtol=0.05)
    ds = ObjectSampleDataset([tmp_path], n_points=64, crop_size=32, cache_dir=tmp_path / "c")
    assert len(ds) == 2


def test_eval_skips_masked_instances_without_a_label(tmp_path):
    """SPD drops instances with too few depth pixels from the labels but not from the masks:
    evaluation scores the labelled ones and does not crash on the others."""
    from priorpose.eval.runner import run_dataset

    rendered, d = _real_like(tmp_path)
    objs = rendered.objects[:1]  # instance 2 (the bowl) is masked but unlabelled
    (d / "0000_label.pkl").write_bytes(pickle.dumps(_spd_label(objs, True), protocol=2))
    rendered.frame.intrinsics.save(tmp_path / "intrinsics.json")
    records = run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False).records
    assert len(records) == 1 and list(records[0].gt_class_ids) == [6]
    assert len(records[0].pred_class_ids) == 1
    # a warm-up pass first changes the timing only
    warm = run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False, warmup=1)
    assert np.array_equal(warm.records[0].pred_sRT, records[0].pred_sRT)
    assert warm.objects == 1 and warm.ms_per_object > 0
    with pytest.raises(ConfigError, match="warmup"):
        run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False, warmup=-1)


def test_eval_on_saved_mask_rcnn_detections(tmp_path):
    """``--detections``: the estimator runs on SPD-style Mask R-CNN results (numpy 1.x-style
    protocol-2 pickle), scores are the detections'; a frame without results is an error."""
    from priorpose.eval.runner import run_dataset

    rendered, d = _real_like(tmp_path)
    objs = rendered.objects[:2]
    (d / "0000_label.pkl").write_bytes(pickle.dumps(_spd_label(objs, True), protocol=2))
    rendered.frame.intrinsics.save(tmp_path / "intrinsics.json")
    res = tmp_path / "results" / "mrcnn_results" / "real_test"
    res.mkdir(parents=True)
    masks = np.stack([rendered.instance_mask == 2, rendered.instance_mask == 1], -1)
    det = {"pred_class_ids": np.array([2, 6], np.int32),
           "pred_scores": np.array([0.8, 0.9], np.float32), "pred_masks": masks,
           "pred_bboxes": np.zeros((2, 4), np.int32)}
    (res / "results_test_scene_1_0000.pkl").write_bytes(pickle.dumps(det, protocol=2))
    run = run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False, detections=res)
    rec = run.records[0]
    assert list(rec.gt_class_ids) == [6, 2]
    assert list(rec.pred_class_ids) == [2, 6]
    np.testing.assert_allclose(rec.pred_scores, [0.8, 0.9], rtol=1e-6)
    (res / "results_test_scene_1_0000.pkl").unlink()
    with pytest.raises(DatasetError, match="no segmentation results"):
        run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False, detections=res)
    from priorpose.errors import ConfigError

    with pytest.raises(ConfigError, match="cannot be combined"):
        run_dataset(tmp_path, "priorpose", None, "Real/test", detections=res,
                    mask_perturb="erode:1")


def test_eval_with_detections_scores_only_the_labelled_frames(tmp_path, capsys):
    """SPD's test lists hold the labelled frames only: a frame without ``_label.pkl`` (no valid
    instance) is not evaluated, so its detections are not false positives; the report says so,
    and says which masks were used (``--subset`` names the subset)."""
    import json

    from priorpose.cli import main
    from priorpose.eval.runner import run_dataset

    rendered, d = _real_like(tmp_path)
    objs = rendered.objects[:2]
    (d / "0000_label.pkl").write_bytes(pickle.dumps(_spd_label(objs, True), protocol=2))
    for suffix in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt"):
        (d / f"0001_{suffix}").write_bytes((d / f"0000_{suffix}").read_bytes())  # no label
    rendered.frame.intrinsics.save(tmp_path / "intrinsics.json")
    res = tmp_path / "results" / "mrcnn_results" / "real_test"
    res.mkdir(parents=True)
    masks = np.stack([rendered.instance_mask == 2, rendered.instance_mask == 1], -1)
    det = {"class_ids": np.array([2, 6], np.int32), "scores": np.array([0.8, 0.9], np.float32),
           "masks": masks, "rois": np.zeros((2, 4), np.int32)}
    for stem in ("0000", "0001"):
        (res / f"results_test_scene_1_{stem}.pkl").write_bytes(pickle.dumps(det, protocol=2))
    run = run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False, detections=res)
    assert [r.image_id for r in run.records] == ["scene_1/0000"]
    assert run.masks == {"kind": "detections", "source": str(res), "frames": 1,
                         "frames_without_label": 1}
    assert main(["eval", "--data", str(tmp_path), "--subset", "Real/test", "--config",
                 "priorpose", "--detections", str(res), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert f"masks: saved detections from {res}; 1 frames, 1 frames without a label skipped" in out
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["masks"]["frames_without_label"] == 1 and sum(m["n_pred"].values()) == 2
    gt = run_dataset(tmp_path, "priorpose", None, "Real/test", progress=False)
    assert gt.masks["kind"] == "ground truth" and gt.masks["frames"] == 2
