"""``priorpose prepare nocs`` on a tiny release in the official layout, and the road from it to
the paper's table: prepare -> train -> eval --detections -> the same numbers from --results."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from nocs_release import REAL_CAM, np1_pickle, write_release

from priorpose.data import safe_pickle
from priorpose.data.nocs_prepare import (
    estimate_handle_visible,
    mug_recentring,
    normalize_model_points,
    prepare_nocs,
)
from priorpose.errors import DatasetError
from priorpose.geometry.pnp import solve_pnp
from priorpose.geometry.rotations import random_rotation, rotation_about_axis
from priorpose.geometry.similarity import ransac_umeyama, umeyama

# the tiny network of tests/test_experiments_recipe.py
TINY = ["model.d_model=32", "model.n_blocks=1", "model.n_heads=2", "model.n_obs_seeds=16",
        "model.n_prior_seeds=16", "model.knn_k=8", "model.pose_hidden=32", "model.n_obs=64",
        "model.crop_size=32"]
TRAIN_KEYS = ["class_ids", "bboxes", "scales", "rotations", "translations", "instance_ids",
              "model_list"]
TEST_KEYS = ["class_ids", "bboxes", "instance_ids", "model_list", "size", "scales", "rotations",
             "translations", "poses", "handle_visibility"]


def _angle_deg(R1, R2) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R1 @ R2.T) - 1) / 2, -1, 1))))


# ----------------------------------------------------------------------------- the fits


def test_ransac_umeyama_rejects_outliers_that_break_a_plain_fit():
    rng = np.random.default_rng(0)
    src = rng.uniform(-0.5, 0.5, (400, 3))
    R, t, s = random_rotation(rng), np.array([0.1, -0.05, 0.9]), 0.25
    dst = s * src @ R.T + t
    dst[:80] = rng.uniform(-1, 1, (80, 3)) + [0, 0, 1]  # 20 % gross outliers (mixed pixels)
    plain = umeyama(src, dst)
    assert _angle_deg(plain.R, R) > 1 or abs(plain.s / s - 1) > 0.02
    fit = ransac_umeyama(src, dst, np.random.default_rng(1))
    assert fit is not None and 0.78 <= fit.inlier_ratio <= 0.81
    np.testing.assert_allclose(fit.transform.R, R, atol=1e-9)
    assert abs(fit.transform.s - s) < 1e-9
    np.testing.assert_allclose(fit.transform.t, t, atol=1e-9)
    # the NOCS rule: an inlier ratio under 0.1 is a failure
    assert ransac_umeyama(src, rng.uniform(-1, 1, (400, 3)), np.random.default_rng(2)) is None


def test_solve_pnp_recovers_the_pose_from_pixels():
    rng = np.random.default_rng(4)
    K = REAL_CAM.K
    obj = rng.uniform(-0.08, 0.08, (300, 3))
    R0, t0 = rotation_about_axis("x", 2.2) @ rotation_about_axis("y", 0.4), np.array(
        [0.03, -0.02, 0.8])
    p = obj @ R0.T + t0
    img = np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], 1)
    fit = solve_pnp(obj, img, K)  # from the DLT
    assert np.allclose(fit.R, R0, atol=1e-8) and np.allclose(fit.t, t0, atol=1e-8)
    noisy = solve_pnp(obj, img + rng.normal(0, 0.3, img.shape), K,
                      init=(rotation_about_axis("z", 0.2) @ R0, t0 + 0.02))
    assert _angle_deg(noisy.R, R0) < 1.0 and np.linalg.norm(noisy.t - t0) < 0.005
    assert 0.2 < noisy.rms_px < 0.6


def test_model_normalisation_is_spds():
    from priorpose.synth import generate_instance, sample_surface

    mug = generate_instance("mug", 7)
    pts = sample_surface(mug, 2048, seed=0)  # NOCS frame: box centred, handle along +x
    cam, meta = normalize_model_points(pts * [1, 1, -1], "camera", "mug", "m")
    shift, scale = meta
    # the body's axis is the new origin: the side opposite the handle at x = -radius
    r_body = (pts[:, 2].max() - pts[:, 2].min()) / 2
    assert abs(shift[0] - (-r_body - pts[:, 0].min())) < 1e-12 and shift[1] == shift[2] == 0
    np.testing.assert_allclose(np.linalg.norm(2 * np.abs(cam).max(0)), 1.0, rtol=1e-12)
    np.testing.assert_allclose(cam, scale * (pts + shift), atol=1e-12)  # z flipped back
    assert abs(cam[:, 0].min() / scale + r_body) < 1e-9
    # a hand-set SPD shift wins over the rule
    assert mug_recentring(pts, "3a7439cfaa9af51faf1af397e14a566d")[0].tolist() == [0.115, 0, 0]
    bowl = sample_surface(generate_instance("bowl", 1), 512, seed=0)
    real, none = normalize_model_points(bowl * 0.3, "real", "bowl", "b", extents_m=[0.3, 0, 0])
    assert none is None and np.allclose(real, bowl)
    with pytest.raises(DatasetError, match="extents"):
        normalize_model_points(bowl, "real", "bowl", "b")


def test_handle_visibility_estimate_matches_the_rendered_truth():
    """Two views of one mug, handle towards and away from the camera: the estimate from its
    coord-map pixels agrees with the renderer's visibility."""
    from nocs_release import CAMERA_CAM, _scene

    from priorpose.synth import generate_instance, render_scene, sample_surface

    mug = generate_instance("mug", 11)
    pts = sample_surface(mug, 1024, seed=0)
    shift, scale = mug_recentring(pts)
    radius = float(np.abs(scale * (pts + shift))[:, 2].max())
    seen = []
    for handle in ("visible", "away"):
        r = render_scene(_scene(3, CAMERA_CAM, [("mug", mug, np.array([.1, .09, .08]), "m")],
                                handle), None, nthreads=1)
        m = r.instance_mask == 1
        seen.append((estimate_handle_visible(r.nocs_map[m], shift, scale, radius),
                     r.objects[0].handle_visible))
    assert seen == [(True, True), (False, False)]


# ----------------------------------------------------------------------------- prepare


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("nocs") / "NOCS"
    return write_release(root)


@pytest.fixture(scope="module")
def prepared(release, tmp_path_factory):
    """``priorpose prepare nocs`` run once, through the CLI: ``(out, report, printed)``."""
    import contextlib
    import io

    from priorpose.cli import main

    out = tmp_path_factory.mktemp("prepared") / "NOCS"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["prepare", "nocs", "--root", str(release.root), "--out", str(out),
                     "--quiet", "--prior-points", "64", "--prior-iterations", "3"]) == 0
    return out, json.loads((out / "prepare_nocs.json").read_text()), buf.getvalue()


def _labels(out, subset):
    return {p.relative_to(out / subset).as_posix()[: -len("_label.pkl")]: safe_pickle.load(p)
            for p in sorted((out / subset).rglob("*_label.pkl"))}


def test_prepare_writes_spd_labels_models_and_priors(release, prepared):
    out, rep, printed = prepared
    assert "CAMERA/train: 2/4 frames labelled" in printed and "missing file: 1" in printed
    mug_meta = safe_pickle.load(out / "obj_models" / "mug_meta.pkl")
    for subset, frames in release.frames.items():
        labels = _labels(out, subset)
        for name, label in labels.items():
            test = subset in ("CAMERA/val", "Real/test")
            assert list(label) == (TEST_KEYS if test else TRAIN_KEYS)
            assert label["bboxes"].dtype == np.int32 and label["scales"].dtype == np.float32
            assert label["rotations"].dtype == label["translations"].dtype == np.float32
            assert isinstance(label["instance_ids"], list)
            assert isinstance(label["class_ids"], np.ndarray if test else list)
            truth = {o.instance_id: o for o in frames[name]}
            for k, iid in enumerate(label["instance_ids"]):
                o = truth[iid]
                R, t, s = (np.asarray(label[x][k], dtype=np.float64)
                           for x in ("rotations", "translations", "scales"))
                if o.category == "mug":  # SPD's re-labelling: origin on the body axis
                    shift, s0 = mug_meta[o.model_id]
                    t, s = t + s * s0 * R @ shift, s * s0
                assert _angle_deg(R, o.R) < 1.0, (subset, name, iid)
                assert np.linalg.norm(t - o.t) < 0.004 and abs(s / o.scale - 1) < 0.01
                if test:
                    np.testing.assert_allclose(label["poses"][k][:3, :3],
                                               label["scales"][k] * label["rotations"][k],
                                               rtol=1e-6, atol=1e-7)
    # what was skipped, and why (SPD's rules)
    cam = rep["subsets"]["CAMERA/train"]
    assert cam["frames"] == 4 and cam["labelled"] == 2
    assert cam["rejected"] == {"missing file": 1,
                               "an object covers the image (rendering error)": 1}
    assert cam["instances_dropped"] == {"in meta.txt, not in the mask": 1,
                                        "fewer than 64 valid depth pixels": 1}
    assert cam["pose_source"] == {"coord_fit": cam["instances"]} and cam["instances"] == 5
    real_test = rep["subsets"]["Real/test"]
    assert real_test["instances_dropped"] == {"fewer than 64 valid depth pixels": 1}
    assert real_test["pose_source"] == {"gts": real_test["instances"]}
    assert rep["subsets"]["Real/train"]["pose_source"] == {"pnp": 6}
    assert rep["subsets"]["CAMERA/val"]["pose_source"] == {"gts": 3,
                                                           "coord_fit (no gts file)": 3}
    # the 30-pixel bottle is in the gts (NOCS order) but not labelled: the poses still match
    assert _labels(out, "Real/test")["scene_1/0000"]["instance_ids"] == [1, 3, 4]
    # mug handles: NOCS's annotation where given (Real/test), else estimated from the coord map
    assert real_test["handle_visibility_source"]["nocs_results"] == 3
    assert rep["subsets"]["CAMERA/val"]["handle_visibility_source"]["coord-map estimate"] == 2
    for subset in ("CAMERA/val", "Real/test"):
        for name, label in _labels(out, subset).items():
            truth = {o.instance_id: o for o in release.frames[subset][name]}
            for k, iid in enumerate(label["instance_ids"]):
                o = truth[iid]
                assert label["handle_visibility"][k] == int(o.handle_visible or o.category != "mug")
    # model points: 1024 per model, SPD-normalised (mugs to a unit box diagonal)
    for key in ("camera_train", "camera_val", "real_train", "real_test"):
        models = safe_pickle.load(out / "obj_models" / f"{key}.pkl")
        assert len(models) == 6 and all(v.shape == (1024, 3) for v in models.values())
        mug = next(v for k, v in models.items() if "mug" in k)
        np.testing.assert_allclose(np.linalg.norm(2 * np.abs(mug).max(0)), 1.0, rtol=1e-9)
    assert rep["models"]["camera_train"]["skipped"] == {}  # a distractor synset is no model
    from priorpose.core.prior import CategoryPrior

    priors = CategoryPrior.load_all(out / "priors")
    assert sorted(priors) == sorted(rep["priors"]) and priors["mug"].points.shape == (64, 3)
    assert rep["priors"]["mug"]["instances"] == 2  # one CAMERA and one REAL train mug
    # the output is a dataset: its frames link to the release, the reader reads the labels
    link = out / "CAMERA" / "train" / "00000" / "0000_color.png"
    assert link.is_symlink()
    assert link.resolve() == (release.root / "CAMERA/train/00000/0000_color.png").resolve()
    assert not (out / "CAMERA" / "train" / "00000" / "0002_color.png").exists()  # rejected
    from priorpose.data.nocs_format import list_frames, read_frame

    refs = list_frames(out / "Real" / "train")
    assert len(refs) == 2 and refs[0].intrinsics == REAL_CAM
    cam_refs = list_frames(out / "CAMERA" / "val")  # CAMERA frames read the composed depth
    assert [r.depth_path.name for r in cam_refs] == ["0000_composed.png", "0001_composed.png"]
    objs = read_frame(refs[0], with_models=False, with_coord=False).labeled_objects
    assert len(objs) == 3 and all(o.size is not None for o in objs)


def test_prepare_resumes_and_refuses_other_settings(release, prepared, tmp_path):
    import shutil

    out = tmp_path / "NOCS"
    shutil.copytree(prepared[0], out, symlinks=True)
    first = prepared[1]["subsets"]
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*_label.pkl")}
    again = prepare_nocs(release.root, out, prior_points=64, prior_iterations=3, progress=False)
    assert all(s["labelled_this_run"] == 0 for s in again.subsets.values())
    assert {k: v["rejected"] for k, v in again.subsets.items()} == {
        k: v["rejected"] for k, v in first.items()}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*_label.pkl")} == stamp
    assert again.models["camera_train"]["resumed"] and again.priors["mug"]["resumed"]
    # a killed run: a label whose outcome never reached the log is kept, not redone
    log = out / ".prepare_nocs" / "frames.jsonl"
    log.write_text("\n".join(log.read_text().splitlines()[:-1]) + "\n{\"subs")
    third = prepare_nocs(release.root, out, prior_points=64, prior_iterations=3, progress=False)
    assert {k: v["labelled"] for k, v in third.subsets.items()} == {
        k: v["labelled"] for k, v in first.items()}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*_label.pkl")} == stamp
    with pytest.raises(DatasetError, match="other settings"):
        prepare_nocs(release.root, out, seed=1, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="none of"):
        prepare_nocs(tmp_path / "empty", progress=False)
    with pytest.raises(DatasetError, match="not valid"):
        prepare_nocs(release.root, tmp_path / "o", subsets=["CAMERA/test"], progress=False)


def test_prepare_in_parallel_writes_the_same_labels(release, prepared, tmp_path):
    rep = prepare_nocs(release.root, tmp_path / "b", subsets=["CAMERA/train"], workers=2,
                       prior_points=16, prior_iterations=1, progress=False,
                       composed_depth=False)
    from priorpose.data.nocs_format import list_frames  # SPD's depth: _depth.png

    assert {r.depth_path.name for r in list_frames(tmp_path / "b")} == {"0000_depth.png",
                                                                       "0001_depth.png"}
    assert rep.subsets["CAMERA/train"] == {**prepared[1]["subsets"]["CAMERA/train"],
                                           "labelled_this_run": 2}
    a, b = _labels(prepared[0], "CAMERA/train"), _labels(tmp_path / "b", "CAMERA/train")
    assert a.keys() == b.keys()
    for name in a:  # the same seeded draws in any process
        for key in TRAIN_KEYS:
            np.testing.assert_array_equal(np.asarray(a[name][key]), np.asarray(b[name][key]))


def test_numpy1_pickles_of_the_release_are_read(tmp_path):
    p = tmp_path / "x.pkl"
    p.write_bytes(np1_pickle({"gt_RTs": np.eye(4)[None], "image_path": "a"}))
    assert b"numpy.core" in p.read_bytes() and b"numpy._core" not in p.read_bytes()
    assert safe_pickle.load(p)["gt_RTs"].shape == (1, 4, 4)


# ----------------------------------------------------------------------------- the road


def test_download_to_table_prepare_train_eval_detections(release, prepared, tmp_path, monkeypatch,
                                                          capsys):
    """The recipe of docs/datasets.md at tiny sizes, through the CLI: ``prepare nocs`` (the
    ``prepared`` fixture) -> ``train`` -> ``eval --detections`` (Mask R-CNN pickles) -> the same
    numbers from ``eval --results`` on the results pickles it wrote; the GT-mask mode."""
    import torch

    from priorpose.cli import main

    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)
    root = release.root
    os.symlink(prepared[0], tmp_path / "NOCS")  # `priorpose prepare nocs --out NOCS` (fixture)
    train = ["train", "--config", "cpu-small", "--out", "runs/nocs",
             "--set", "data.train_roots=[NOCS/CAMERA/train,NOCS/Real/train]",
             "--set", "data.val_roots=[]", "--set", "data.priors_dir=NOCS/priors",
             "--set", "train.steps=3", "--set", "train.batch_size=2",
             "--set", "train.warmup_steps=0", "--set", "train.progress=false",
             "--set", "train.checkpoint_every=3", "--set", f"data.sample_cache={tmp_path / 'c'}"]
    for kv in TINY:
        train += ["--set", kv]
    assert main(train) == 0
    (tmp_path / "nocs.yaml").write_text("backend: priorpose\ncheckpoint: runs/nocs\n"
                                        "priors: NOCS/priors\nsegmenter: null\n")
    capsys.readouterr()
    for subset, det in (("Real/test", "real_test"), ("CAMERA/val", "val")):
        rep = f"reports/{det}"
        assert main(["eval", "--data", "NOCS", "--subset", subset, "--config", "nocs.yaml",
                     "--detections", str(root / "results" / "mrcnn_results" / det),
                     "--out", rep]) == 0
        table = capsys.readouterr().out
        assert f"masks: saved detections from {root / 'results' / 'mrcnn_results' / det}" in table
        assert "mean (all 6)" in table and "with GT)" in table
        metrics = json.loads((tmp_path / rep / "metrics.json").read_text())
        assert metrics["masks"]["kind"] == "detections" and metrics["masks"]["frames"] == 2
        labels = _labels(tmp_path / "NOCS", subset)
        assert sum(metrics["n_gt"].values()) == sum(len(v["instance_ids"]) for v in labels.values())
        # 4 (Real/test) or 3 (CAMERA/val) detections per frame + one false positive
        assert sum(metrics["n_pred"].values()) == sum(len(v["instance_ids"]) + 1 + (
            subset == "Real/test" and k == "scene_1/0000") for k, v in labels.items())
        # the ground truth of the results pickles is the prepared labels'
        for name, label in labels.items():
            res = safe_pickle.load(tmp_path / rep / "results" / f"results_{name.replace('/', '_')}.pkl")
            np.testing.assert_allclose(res["gt_RTs"], label["poses"], atol=1e-6)
            np.testing.assert_allclose(res["gt_scales"], label["size"], rtol=1e-6)
            assert res["gt_handle_visibility"].tolist() == label["handle_visibility"].tolist()
        assert main(["eval", "--results", f"{rep}/results", "--out", f"{rep}-again"]) == 0
        again = json.loads((tmp_path / f"{rep}-again" / "metrics.json").read_text())
        for key in ("mAP", "mAP_present_classes", "per_class", "n_gt", "n_pred"):
            assert again[key] == metrics[key], key
        assert again["masks"]["kind"] == "as in the results files"
        assert any(v for v in metrics["mAP_present_classes"].values())  # not all zero
    # the GT-mask mode says so too
    assert main(["eval", "--data", "NOCS", "--subset", "Real/test", "--config", "nocs.yaml",
                 "--out", "reports/gt"]) == 0
    assert "masks: ground-truth instance masks" in capsys.readouterr().out
    gt = json.loads((tmp_path / "reports" / "gt" / "metrics.json").read_text())
    assert gt["masks"] == {"kind": "ground truth", "source": "_mask.png", "perturbation": None,
                           "frames": 2, "frames_without_label": 0}
    assert "masks: ground-truth" in (tmp_path / "reports" / "gt" / "table.txt").read_text()


def test_prepare_from_spd_model_pickles_without_meshes(release, prepared, tmp_path):
    """``obj_models`` holding SPD's pickles (and ``mug_meta.pkl``) instead of the meshes: they
    are used as they are (never overwritten), and the labels are the same."""
    import shutil

    root = tmp_path / "NOCS"
    shutil.copytree(release.root, root, ignore=shutil.ignore_patterns("obj_models"))
    (root / "obj_models").mkdir()
    for f in (prepared[0] / "obj_models").glob("*.pkl"):
        shutil.copy(f, root / "obj_models" / f.name)
    for f in (release.root / "obj_models").glob("real_*/*.txt"):  # REAL extents: the PnP scale
        (root / "obj_models" / f.parent.name).mkdir(exist_ok=True)
        shutil.copy(f, root / "obj_models" / f.parent.name / f.name)
    rep = prepare_nocs(root, tmp_path / "out", prior_points=16, prior_iterations=1,
                       progress=False)
    assert rep.models["real_test"]["file"] == str(root / "obj_models" / "real_test.pkl")
    assert rep.priors["mug"]["instances"] == 0  # categories come from the mesh folders
    for subset in release.frames:
        a, b = _labels(prepared[0], subset), _labels(tmp_path / "out", subset)
        assert a.keys() == b.keys()
        for name in a:
            for key in a[name]:
                np.testing.assert_array_equal(np.asarray(a[name][key]), np.asarray(b[name][key]))
