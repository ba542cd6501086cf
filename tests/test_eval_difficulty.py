"""Robustness bins: visible fraction, camera distance, binning of records, ``eval --bins``."""

import json

import numpy as np
import pytest
from test_eval_helpers import BASE_R, record, srt

from priorpose.core import NOCS_CATEGORIES
from priorpose.data import nocs_format as nf
from priorpose.errors import ConfigError, DatasetError, InvalidInputError
from priorpose.eval import evaluate
from priorpose.eval.difficulty import (
    Binning,
    count_unbinned,
    distance_m,
    evaluate_bins,
    load_mesh,
    object_attributes,
    parse_bins,
    render_silhouette,
    split_records,
    visible_fraction,
)
from priorpose.synth import generate_instance, render_scene, sample_scene


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """Two 160x120 SynthNOCS-style test frames written with ``write_frame``."""
    from priorpose.core import CameraIntrinsics

    cam = CameraIntrinsics(577.5 / 4, 577.5 / 4, 319.5 / 4, 239.5 / 4, 160, 120)
    root = tmp_path_factory.mktemp("synth")
    rendered = []
    for k, seed in enumerate((3, 5)):
        r = render_scene(sample_scene(seed, cam, split="test", n_objects=(3, 3), n_distractors=1),
                         nthreads=1)
        nf.write_frame(root / "test", f"00000/{k:04d}", r)
        rendered.append(r)
    return root, rendered


def _labeled(frame):
    return [o for o in frame.objects if not o.is_distractor and o.category in NOCS_CATEGORIES
            and np.any(frame.instance_mask == o.instance_id)]


def test_unoccluded_object_is_fully_visible_and_half_mask_is_half(small_camera):
    r = render_scene(sample_scene(7, small_camera, split="test", n_objects=(1, 1), n_distractors=0),
                     nthreads=1)
    obj = r.objects[0]
    inst = r.scene.objects[0].instance
    mask = r.instance_mask == obj.instance_id
    assert mask.sum() > 200
    args = (inst.mesh.vertices, inst.mesh.faces, obj.scale, obj.rotation, obj.translation,
            small_camera)
    assert visible_fraction(*args, mask) > 0.9
    # the silhouette rendered alone is the renderer's own mask when nothing occludes
    sil = render_silhouette(*args)
    assert abs(int(sil.sum()) - int(mask.sum())) <= 2
    half = mask.copy()
    ys, xs = np.nonzero(mask)
    order = np.lexsort((ys, xs))
    keep = order[: len(order) // 2]  # the left half of the pixels
    half[:] = False
    half[ys[keep], xs[keep]] = True
    assert visible_fraction(*args, half) == pytest.approx(0.5, abs=0.03)
    assert visible_fraction(*args, int(half.sum())) == visible_fraction(*args, half)
    # behind the camera: no silhouette -> NaN
    assert np.isnan(visible_fraction(*args[:4], -np.asarray(obj.translation), small_camera, mask))


def test_occluded_and_distance_attributes_from_a_written_dataset(tiny_dataset):
    root, rendered = tiny_dataset
    refs = nf.list_frames(root, "test")
    assert len(refs) == 2
    fracs = []
    for ref, r in zip(refs, rendered):
        frame = nf.read_frame(ref)
        objs = _labeled(frame)
        a = object_attributes(frame, objs)
        np.testing.assert_allclose(a["distance"], [np.linalg.norm(o.translation) for o in objs])
        assert distance_m(objs[0].translation) == pytest.approx(float(np.linalg.norm(objs[0].translation)))
        np.testing.assert_allclose(distance_m(np.array([o.translation for o in objs])), a["distance"])
        assert np.all((a["visibility"] >= 0) & (a["visibility"] <= 1))
        for o, v in zip(objs, a["visibility"]):
            # the reference: the renderer's unoccluded count from its own mesh
            so = r.scene.objects[o.instance_id - 1]
            sil = render_silhouette(so.instance.mesh.vertices, so.instance.mesh.faces, so.scale,
                                    so.rotation, so.translation, ref.intrinsics)
            expect = min(1.0, (frame.instance_mask == o.instance_id).sum() / sil.sum())
            assert v == pytest.approx(expect, abs=1e-9)
        fracs += list(a["visibility"])
        assert list(object_attributes(frame, objs, ["distance"])) == ["distance"]
    assert max(fracs) > 0.9 and min(fracs) < 0.9  # seed 3 has an object behind another


def test_mesh_lookup(tmp_path):
    import trimesh

    with pytest.raises(DatasetError, match=r"meshes/user-thing\{\.obj"):
        load_mesh(tmp_path / "obj_models", "user-thing")
    with pytest.raises(DatasetError, match="no mesh for model 'user-thing'"):
        load_mesh(None, "user-thing")
    v, f = load_mesh(None, "mug-900001")  # procedural: regenerated
    np.testing.assert_allclose(v, generate_instance("mug", 900001).mesh.vertices)
    mdir = tmp_path / "obj_models"
    (mdir / "meshes").mkdir(parents=True)
    (mdir / "points").mkdir()
    box = trimesh.creation.box(extents=[0.6, 0.5, 0.62])
    box.export(mdir / "meshes" / "box-1.ply")
    np.save(mdir / "points" / "box-1.npy", box.sample(256).astype(np.float32))
    v, f = load_mesh(mdir, "box-1")
    assert v.shape[1] == 3 and len(f) == 12
    box.export(mdir / "meshes" / "box-2.obj")
    np.save(mdir / "points" / "box-2.npy", 10 * box.sample(256).astype(np.float32))  # metres
    with pytest.raises(DatasetError, match="NOCS units"):
        load_mesh(mdir, "box-2")
    np.save(mdir / "points" / "can-900002.npy", np.zeros((1024, 3), np.float32))
    with pytest.raises(DatasetError, match="regenerated"):
        load_mesh(mdir, "can-900002")


def _bin_records():
    """3 images (one empty) with GT at the given distances; prediction k is GT k exactly."""
    recs, values, idx = [], [], []
    dists = [[0.4, 0.9], [0.7, 0.45, 1.5], []]
    for i, ds in enumerate(dists):
        gt = [(1 + (i + k) % 6, srt(BASE_R, [0.0, 0.0, d], 0.2)) for k, d in enumerate(ds)]
        pred = [(c, T, 0.5 + 0.1 * k) for k, (c, T) in enumerate(gt)]
        recs.append(record(f"im{i}", gt, pred))
        values.append(np.array(ds))
        idx.append(np.arange(len(ds)))
    return recs, values, idx


def test_split_records_keeps_gt_and_its_predictions_together():
    recs, values, _ = _bin_records()
    b = Binning("distance", (0, 0.5, 1.0, 10))
    parts = split_records(recs, values, b)
    assert [len(p) for p in parts] == [3, 3, 3]
    n_gt = [sum(len(r.gt_class_ids) for r in p) for p in parts]
    n_pred = [sum(len(r.pred_class_ids) for r in p) for p in parts]
    assert n_gt == [2, 2, 1] and n_pred == n_gt
    assert sum(n_gt) == sum(len(r.gt_class_ids) for r in recs)
    for p in parts:
        for r in p:
            np.testing.assert_array_equal(r.gt_class_ids, r.pred_class_ids)
            np.testing.assert_allclose(r.gt_sRT, r.pred_sRT)
    # shuffled predictions with an explicit source index, one missing, one from nowhere
    r0 = recs[1]
    perm = [2, 0]
    shuffled = type(r0)(r0.image_id, r0.gt_class_ids, r0.gt_sRT, r0.gt_scales,
                        r0.gt_handle_visible, r0.pred_class_ids[perm + [1]],
                        r0.pred_sRT[perm + [1]], r0.pred_scales[perm + [1]],
                        r0.pred_scores[perm + [1]])
    parts = split_records([shuffled], [values[1]], b, [np.array([2, 0, -1])])
    assert [len(p[0].pred_class_ids) for p in parts] == [0, 1, 1]
    np.testing.assert_allclose(parts[1][0].pred_sRT[0], r0.gt_sRT[0])
    np.testing.assert_allclose(parts[2][0].pred_sRT[0], r0.gt_sRT[2])
    missing = type(r0)(r0.image_id, r0.gt_class_ids, r0.gt_sRT, r0.gt_scales,
                       r0.gt_handle_visible, r0.pred_class_ids[perm], r0.pred_sRT[perm],
                       r0.pred_scales[perm], r0.pred_scores[perm])
    parts = split_records([missing], [values[1]], b, [np.array(perm)])
    assert [len(p[0].gt_class_ids) for p in parts] == [1, 1, 1]
    assert [len(p[0].pred_class_ids) for p in parts] == [0, 1, 1]
    with pytest.raises(InvalidInputError, match="pred_gt_index"):
        split_records([missing], [values[1]], b)  # P != K needs the index
    # NaN and out-of-range values are in no bin
    vals = [np.array([np.nan, 0.9]), np.array([0.7, 0.45, 11.0]), np.array([])]
    assert count_unbinned(vals, b) == 2
    assert sum(len(r.gt_class_ids) for p in split_records(recs, vals, b) for r in p) == 3


def test_evaluate_bins_perfect_predictions_score_100_in_every_bin():
    recs, values, idx = _bin_records()
    res = evaluate_bins(recs, values, Binning("distance", (0, 0.5, 1.0, 10)), idx)
    assert [r.n_gt for r in res] == [2, 2, 1] and [r.label for r in res][0] == "[0, 0.5)"
    for r in res:
        m = r.present_mean()
        assert m["IoU50"] == pytest.approx(100) and m["5deg2cm"] == pytest.approx(100)
        # the official six-class mean counts the absent classes as 0
        assert r.result.headline()["IoU50"] < 100
    assert evaluate(recs).headline()["IoU50"] == pytest.approx(100 * 4 / 6)  # classes 1-4 only


@pytest.mark.parametrize("spec", ["occlusion:0,1", "visibility", "visibility:0.5",
                                  "visibility:0,0.7,0.4", "distance:0,a,1", "distance:0,inf"])
def test_bad_bins_spec_raises_config_error(spec):
    with pytest.raises(ConfigError, match="visibility|increasing|numbers"):
        parse_bins(spec)


def test_bins_spec_parses():
    b = parse_bins("visibility:0,0.4,0.7,1.01")
    assert b.name == "visibility" and b.edges == (0.0, 0.4, 0.7, 1.01)
    np.testing.assert_array_equal(b.assign([0.0, 0.39, 0.4, 1.0, 1.01, np.nan, -0.1]),
                                  [0, 0, 1, 2, -1, -1, -1])
    with pytest.raises(ConfigError, match=r"\['visibility', 'distance'\]"):
        parse_bins("size:0,1")


def test_cli_bins_end_to_end(tiny_dataset, tmp_path, capsys):
    from priorpose.cli import main

    root, _ = tiny_dataset
    out = tmp_path / "report"
    rc = main(["eval", "--data", str(root), "--split", "test", "--config", "geometric",
               "--bins", "visibility:0,0.7,1.01", "--bins", "distance:0,0.6,10", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "by visibility" in text and "by distance" in text and "5deg2cm" in text
    bins = json.loads((out / "bins.json").read_text())
    assert [b["attribute"] for b in bins] == ["visibility", "distance"]
    total = json.loads((out / "metrics.json").read_text())["n_gt"]
    for b in bins:
        assert sum(x["n_gt"] for x in b["bins"]) + b["n_unbinned"] == sum(total.values())
        assert sum(x["n_pred"] for x in b["bins"]) <= sum(total.values())
    capsys.readouterr()
    assert main(["eval", "--results", str(out / "results"), "--bins", "distance:0,1"]) == 1
    assert "--bins needs --data" in capsys.readouterr().err
    assert main(["eval", "--data", str(root), "--config", "geometric", "--bins", "depth:0,1"]) == 1
    assert "['visibility', 'distance']" in capsys.readouterr().err
