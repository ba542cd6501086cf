"""The command line, end to end, on data the tests render."""

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from priorpose.cli import main


def test_backends_lists_builtins_and_plugin(capsys):
    assert main(["backends"]) == 0
    out = capsys.readouterr().out
    assert "tabletop" in out and "geometric" in out


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_predict_from_files(tmp_path, capsys):
    from priorpose.synth import render_scene, sample_scene

    r = render_scene(sample_scene(3, split="test", n_objects=2, n_distractors=0))
    Image.fromarray(r.frame.color).save(tmp_path / "c.png")
    Image.fromarray(np.round(r.frame.depth * 1000).astype(np.uint16)).save(tmp_path / "d.png")
    r.frame.intrinsics.save(tmp_path / "K.json")
    objs = [o for o in r.objects if not o.is_distractor and o.n_pixels > 100]
    labels = np.zeros(r.instance_mask.shape, np.uint8)
    for k, o in enumerate(objs, start=1):
        labels[r.instance_mask == o.instance_id] = k
    Image.fromarray(labels).save(tmp_path / "m.png")
    cats = ",".join(o.category for o in objs)
    rc = main(["predict", "--color", str(tmp_path / "c.png"), "--depth", str(tmp_path / "d.png"),
               "--intrinsics", str(tmp_path / "K.json"), "--masks", str(tmp_path / "m.png"),
               "--categories", cats, "--out", str(tmp_path / "out")])
    assert rc == 0
    doc = json.loads((tmp_path / "out" / "poses.json").read_text())
    poses = doc["objects"]
    assert [p["category"] for p in poses] == [o.category for o in objs]
    assert [p["mask_id"] for p in poses] == list(range(1, len(objs) + 1))
    for p, o in zip(poses, objs):
        assert p["status"] == "ok"
        assert np.linalg.norm(np.array(p["translation_m"]) - o.translation) < 0.05
    assert doc["intrinsics"] == {"fx": r.frame.intrinsics.fx, "fy": r.frame.intrinsics.fy,
                                 "cx": r.frame.intrinsics.cx, "cy": r.frame.intrinsics.cy,
                                 "width": 640, "height": 480}
    from priorpose import __version__

    est = doc["estimator"]
    assert est["priorpose_version"] == __version__ and est["backend"]["name"] == "priorpose"
    from priorpose.models.registry import DEFAULT_MODEL, get_model

    shipped = get_model(DEFAULT_MODEL).weights  # the metadata names the file that ran
    assert est["model"]["name"] == Path(shipped.file).stem
    assert est["model"]["sha256"] == shipped.sha256
    assert est["model"]["model"] == DEFAULT_MODEL  # the registered name
    assert (tmp_path / "out" / "overlay.png").is_file()
    # the folder opens in the 3D viewer, with the observed points of every object
    assert main(["view", str(tmp_path / "out"), "--out", str(tmp_path / "view.html")]) == 0
    from priorpose.viz.viewer import load_view

    rows = load_view(tmp_path / "out").data["rows"]
    assert [r["mask_id"] for r in rows] == list(range(1, len(objs) + 1))
    assert all(r["points"] and r["pred"] for r in rows)


def test_predict_binary_mask_is_one_instance_and_an_empty_one_is_an_error(tmp_path, capsys):
    from priorpose.synth import render_scene, sample_scene

    r = render_scene(sample_scene(5, split="test", n_objects=1, n_distractors=0))
    obj = next(o for o in r.objects if not o.is_distractor)
    Image.fromarray(r.frame.color).save(tmp_path / "c.png")
    Image.fromarray(np.round(r.frame.depth * 1000).astype(np.uint16)).save(tmp_path / "d.png")
    r.frame.intrinsics.save(tmp_path / "K.json")
    Image.fromarray(np.where(r.instance_mask == obj.instance_id, 255, 0).astype(np.uint8)).save(
        tmp_path / "bin.png")
    Image.fromarray(np.zeros(r.instance_mask.shape, np.uint8)).save(tmp_path / "empty.png")
    args = ["predict", "--color", str(tmp_path / "c.png"), "--depth", str(tmp_path / "d.png"),
            "--intrinsics", str(tmp_path / "K.json"), "--config", "priorpose",
            "--out", str(tmp_path / "out")]
    assert main([*args, "--masks", str(tmp_path / "bin.png"), "--categories", obj.category]) == 0
    poses = json.loads((tmp_path / "out" / "poses.json").read_text())
    poses = poses["objects"]
    assert len(poses) == 1 and poses[0]["status"] == "ok" and poses[0]["mask_id"] == 255
    assert np.linalg.norm(np.array(poses[0]["translation_m"]) - obj.translation) < 0.05
    assert main([*args, "--masks", str(tmp_path / "empty.png")]) == 1
    assert "holds no instance" in capsys.readouterr().err


def test_predict_reports_bad_input(tmp_path, capsys):
    rc = main(["predict", "--color", str(tmp_path / "nope.png"), "--depth", "x.png",
               "--intrinsics", "camera25"])
    assert rc == 1
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "rot err" in out and "gt-masks" in out
    for name in ("overlay.png", "shapes.png"):
        img = np.asarray(Image.open(tmp_path / name))
        assert img.shape[1:] == (640, 3) and img.std() > 5
    assert np.asarray(Image.open(tmp_path / "overlay.png")).shape[0] == 480
    assert np.asarray(Image.open(tmp_path / "shapes.png")).shape[0] > 480  # the title bar


def test_eval_mask_perturbation():
    from priorpose.errors import ConfigError
    from priorpose.eval.runner import mask_perturbation as _mask_perturbation

    m = np.zeros((20, 20), bool)
    m[5:15, 5:15] = True
    assert _mask_perturbation("erode:2")(m).sum() == 36
    assert _mask_perturbation("dilate:1")(m).sum() == 12 * 12 - 4  # cross-shaped structure
    assert _mask_perturbation(None)(m) is m
    with pytest.raises(ConfigError, match="erode:N"):
        _mask_perturbation("blur:3")


def test_eval_set_overrides_reach_the_estimator(tmp_path, capsys):
    from priorpose.cli.eval_cmd import parse_overrides
    from priorpose.errors import ConfigError

    assert parse_overrides(["outlier_factor=2.5", "n_points=256", "refine=null"]) == {
        "outlier_factor": 2.5, "n_points": 256, "refine": None}
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["outlier_factor"])
    # a bad value is refused by the estimator config, naming the key
    rc = main(["eval", "--data", str(tmp_path), "--config", "geometric",
               "--set", "outlier_factor=0.5"])
    assert rc != 0 and "outlier_factor" in capsys.readouterr().err


def test_bench_ablation_rejects_an_unknown_table(tmp_path, capsys):
    rc = main(["bench", "ablation", "--tables", "A,Q", "--runs", str(tmp_path)])
    assert rc != 0
    err = capsys.readouterr().err
    assert "'Q'" in err and "A" in err and "C" in err


def test_bench_train_times_each_setting_in_its_own_process(tmp_path, capsys):
    import json

    from test_data_helpers import patch_scene

    from priorpose.data import nocs_format as nf

    for i in range(2):
        nf.write_frame(tmp_path / "data" / "train", f"00000/{i:04d}", patch_scene(seed=i))
    out = tmp_path / "bench.json"
    tiny = ["model.d_model=32", "model.n_blocks=1", "model.n_heads=2", "model.n_obs_seeds=16",
            "model.n_prior_seeds=16", "model.knn_k=8", "model.n_obs=64",
            "train.batch_size=2"]
    args = ["bench", "train", "--data", str(tmp_path / "data"), "--steps", "3", "--warmup", "2",
            "--threads", "1", "--out", str(out),
            "--setting", "plain:data.sample_cache=off",
            "--setting", f"cached:data.sample_cache={tmp_path / 'cache'}"]
    for kv in tiny:
        args += ["--set", kv]
    assert main(args) == 0
    rows = json.loads(out.read_text())["train"]
    assert [r["setting"] for r in rows] == ["plain", "cached"]
    assert all(r["samples_per_s"] > 0 and r["outside_loop_s"] > 0 for r in rows)
    assert any((tmp_path / "cache").glob("samples-*/meta.json"))  # the cached run built it
    assert "samples_per_s" in capsys.readouterr().out


def test_eval_on_a_split_with_no_frames_is_an_error_not_an_empty_table(tmp_path, capsys):
    from test_data_helpers import patch_scene

    from priorpose.data import nocs_format as nf

    nf.write_frame(tmp_path / "data" / "Real" / "test" / "scene_1", "0000", patch_scene(seed=0))
    rc = main(["eval", "--data", str(tmp_path / "data"), "--config", "geometric"])
    err = capsys.readouterr().err
    assert rc == 1 and "no frames in split 'test'" in err and "Real/test" in err
