"""Train on your own objects, end to end at tiny sizes: meshes -> prior -> data -> train ->
classifier -> eval -> predict --frames (the path of docs/training.md, through the CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from priorpose import CameraIntrinsics
from priorpose.cli import main

# the tiny network of tests/test_experiments_recipe.py
TINY = ["model.d_model=32", "model.n_blocks=1", "model.n_heads=2", "model.n_obs_seeds=16",
        "model.n_prior_seeds=16", "model.knn_k=8", "model.pose_hidden=32", "model.n_obs=64",
        "model.crop_size=32"]


def _write_meshes(root) -> dict[str, np.ndarray]:
    """Two categories of z-up meshes in millimetres; returns each model's metric extents (m)
    along canonical x, y, z (y = the file's z)."""
    sizes = {}
    for k, (h, r, ext) in enumerate([(180.0, 30.0, "obj"), (150.0, 35.0, "stl")]):
        m = trimesh.creation.cylinder(radius=r, height=h, sections=24)
        (root / "flask").mkdir(parents=True, exist_ok=True)
        m.export(root / "flask" / f"f{k}.{ext}")
        sizes[f"flask-f{k}"] = np.array([2 * r, h, 2 * r]) / 1000
    for k, ((a, b, c), ext) in enumerate([((120.0, 80.0, 60.0), "ply"), ((100.0, 90.0, 40.0),
                                                                          "glb")]):
        m = trimesh.creation.box(extents=[a, b, c])
        (root / "block").mkdir(parents=True, exist_ok=True)
        m.export(root / "block" / f"b{k}.{ext}")
        sizes[f"block-b{k}"] = np.array([a, c, b]) / 1000
    return sizes


def test_train_on_your_own_objects_end_to_end(tmp_path, monkeypatch, capsys):
    import torch

    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)
    sizes = _write_meshes(tmp_path / "meshes")
    CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240).save(tmp_path / "cam.json")

    # 1. priors from the meshes
    for c in ("block", "flask"):
        assert main(["prior", "build", "--meshes", f"meshes/{c}", "--category", c, "--up", "+z",
                     "--points", "64", "--iterations", "5", "--out", f"priors/{c}.npz"]) == 0
    # 2. data: the meshes at their own size, procedural distractors, the camera of cam.json
    common = ["--meshes", "meshes", "--up", "+z", "--keep-metric-size", "--mesh-unit", "mm",
              "--intrinsics", "cam.json", "--quiet", "--out", "data"]
    assert main(["synth", "--split", "train", "--frames", "3", *common]) == 0
    assert main(["synth", "--split", "test", "--frames", "2", *common]) == 0
    for split in ("train", "test"):
        table = json.loads((tmp_path / "data" / split / "categories.json").read_text())
        assert table == {"categories": ["block", "flask"]}
        man = json.loads((tmp_path / "data" / split / "manifest.json").read_text())
        assert set(man["per_category"]) == {"block", "flask"} and man["instances"] > 0
        assert man["recipe"]["meshes"]["unit"] == "mm"
    from priorpose.data.nocs_format import list_frames, read_frame

    refs = list_frames(tmp_path / "data" / "test")
    assert refs and all(r.categories == ("block", "flask") for r in refs)
    objs = [o for r in refs for o in read_frame(r).labeled_objects]
    for o in objs:  # every object has its mesh's metric size (mm -> m), not a drawn one
        assert o.category in ("block", "flask")
        np.testing.assert_allclose(o.size, sizes[o.model_id], atol=2e-4)

    # 3. the pose network for the two categories (a tiny one, a few steps)
    train = ["train", "--config", "cpu-small", "--out", "runs/own",
             "--set", "data.train_roots=[data/train]", "--set", "data.val_roots=[]",
             "--set", "data.priors_dir=priors", "--set", "model.categories=[block,flask]",
             "--set", "train.steps=3", "--set", "train.batch_size=2",
             "--set", "train.warmup_steps=0", "--set", "train.progress=false",
             "--set", "train.checkpoint_every=3", "--set", f"data.sample_cache={tmp_path / 'c'}"]
    for kv in TINY:
        train += ["--set", kv]
    assert main(train) == 0
    from priorpose.train import load_checkpoint

    _, cfg = load_checkpoint(tmp_path / "runs" / "own")
    assert cfg["model"]["categories"] == ["block", "flask"]
    # 4. the category classifier for predict() without labels
    assert main(["train-classifier", "--data", "data/train", "--priors", "priors",
                 "--out", "classifier.safetensors", "--steps", "2", "--batch-size", "4"]) == 0
    (tmp_path / "own.yaml").write_text(
        "backend: priorpose\ncheckpoint: runs/own\npriors: priors\nsegmenter: tabletop\n"
        "classifier: {name: learned, checkpoint: classifier.safetensors}\n")

    # 5. evaluation on the test split, per own category, and again from the saved results
    capsys.readouterr()
    assert main(["eval", "--data", "data", "--split", "test", "--config", "own.yaml",
                 "--out", "reports/own"]) == 0
    metrics = json.loads((tmp_path / "reports" / "own" / "metrics.json").read_text())
    assert set(metrics["per_class"]) == {"block", "flask", "mean"}
    assert sum(metrics["n_gt"].values()) == len(objs)
    assert {k: v for k, v in metrics["n_gt"].items() if v} == {
        c: sum(o.category == c for o in objs) for c in {o.category for o in objs}}
    assert (tmp_path / "reports" / "own" / "results" / "categories.json").is_file()
    assert main(["eval", "--results", "reports/own/results", "--out", "reports/again"]) == 0
    again = json.loads((tmp_path / "reports" / "again" / "metrics.json").read_text())
    assert again["per_class"] == metrics["per_class"] and again["n_gt"] == metrics["n_gt"]
    assert "block" in capsys.readouterr().out

    # 6. a stream of the test frames, categories from the trained classifier
    rc = main(["predict", "--frames", "data/test/00000", "--intrinsics", "cam.json",
               "--config", "own.yaml", "--out", "stream"])
    assert rc == 0
    recs = [json.loads(x) for x in (tmp_path / "stream" / "frames.jsonl").read_text().split("\n")
            if x]
    assert len(recs) == 2 and all(r["ok"] for r in recs)
    assert {r["estimator"]["model"]["name"].split("/")[0] for r in recs} == {"own"}
    found = [o for r in recs for o in r["objects"]]
    assert found and {o["category"] for o in found} <= {"block", "flask"}


def test_synth_mesh_options_need_meshes_and_a_sane_unit(tmp_path, capsys):
    _write_meshes(tmp_path / "meshes")
    base = ["synth", "--split", "train", "--frames", "1", "--out", str(tmp_path / "d"), "--quiet"]
    assert main([*base, "--keep-metric-size"]) == 1
    assert "need --meshes" in capsys.readouterr().err
    m = ["--meshes", str(tmp_path / "meshes")]
    assert main([*base, *m, "--mesh-unit", "mm"]) == 1
    assert "--mesh-unit needs --keep-metric-size" in capsys.readouterr().err
    # millimetre files read as metres: 0.19 km across
    assert main([*base, *m, "--up", "z", "--keep-metric-size"]) == 1
    err = capsys.readouterr().err
    assert "156.2 m across" in err and "in 'mm' it is 0.156 m" in err
    assert main([*base, *m, "--up", "w"]) == 1
    assert "up axis 'w' is not valid" in capsys.readouterr().err


@pytest.mark.parametrize("layout", ["loose", "empty"])
def test_mesh_folder_layout_errors(tmp_path, capsys, layout):
    root = tmp_path / "meshes"
    root.mkdir()
    if layout == "loose":
        trimesh.creation.box().export(root / "a.obj")
    base = ["synth", "--split", "train", "--frames", "1", "--out", str(tmp_path / "d"),
            "--quiet", "--meshes", str(root)]
    assert main(base) == 1
    err = capsys.readouterr().err
    assert ("outside category folders" if layout == "loose" else "no category folders") in err
    if layout == "loose":  # one category for all meshes of the folder
        assert main([*base, "--category", "thing"]) == 0
        assert json.loads((tmp_path / "d" / "train" / "categories.json").read_text()) == {
            "categories": ["thing"]}
