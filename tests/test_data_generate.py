import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("priorpose.synth")

from priorpose.core.camera import CameraIntrinsics  # noqa: E402
from priorpose.data import nocs_format as nf  # noqa: E402
from priorpose.data.generate import GenerationConfig, frame_seed, generate  # noqa: E402
from priorpose.data.synthnocs import synthnocs_config  # noqa: E402

CAM = CameraIntrinsics(120.0, 120.0, 79.5, 59.5, 160, 120)


def _cfg(frames=3, seed=5):
    return GenerationConfig("val", frames=frames, seed=seed, intrinsics=CAM)


def test_frame_seeds_are_distinct_and_stable():
    seeds = {frame_seed(0, s, i) for s in ("train", "val", "test") for i in range(200)}
    assert len(seeds) == 600
    assert frame_seed(0, "test", 7) == frame_seed(0, "test", 7)


def test_generation_is_deterministic_resumable_and_readable(tmp_path):
    m = generate(tmp_path / "a", _cfg(), progress=False)
    generate(tmp_path / "b", _cfg(), progress=False)
    assert m["frames_complete"] == 3 and m["instances"] == sum(m["per_category"].values())
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.*"))
    for rel in files_a:
        if rel.suffix in (".png", ".pkl", ".txt", ".npy"):
            assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    # resume: only the missing frame is rendered again
    split = tmp_path / "a" / "val"
    (split / "00000/0001_label.pkl").unlink()
    before = (split / "00000/0000_color.png").stat().st_mtime_ns
    m2 = generate(tmp_path / "a", _cfg(), progress=False)
    assert m2["frames_complete"] == 3
    assert (split / "00000/0000_color.png").stat().st_mtime_ns == before
    assert json.loads((split / "manifest.json").read_text())["instances"] == m["instances"]
    # a different recipe in the same folder is refused
    with pytest.raises(Exception, match="different recipe"):
        generate(tmp_path / "a", _cfg(seed=6), progress=False)
    refs = nf.list_frames(tmp_path / "a")
    assert len(refs) == 3 and refs[0].intrinsics == CAM
    fr = nf.read_frame(refs[0])
    assert all(o.model_points is not None for o in fr.labeled_objects)


def test_parallel_equals_serial(tmp_path):
    generate(tmp_path / "s", _cfg(frames=4), progress=False)
    generate(tmp_path / "p", _cfg(frames=4), workers=2, progress=False)
    for p in (tmp_path / "s").rglob("*_label.pkl"):
        q = tmp_path / "p" / p.relative_to(tmp_path / "s")
        assert p.read_bytes() == q.read_bytes()


def test_cli_and_synthnocs_recipe(tmp_path, capsys):
    from priorpose.cli import synth_cmd

    parser = argparse.ArgumentParser()
    synth_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["synth", "--out", str(tmp_path), "--split", "train", "--frames",
                              "1", "--quiet"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["name"] == "SynthNOCS" and out["frames_complete"] == 1
    assert synthnocs_config("test").seed == 2026 and synthnocs_config("test").frames == 300
    assert synthnocs_config("train", 50).frames == 50
    with pytest.raises(KeyError):
        synthnocs_config("test", 10)
    assert np.isclose(replace(synthnocs_config("val")).intrinsics.fx, 577.5)


def test_a_scene_no_depth_camera_could_measure_is_drawn_again(tmp_path):
    """SynthNOCS train frame 1235's first scene puts the camera a centimetre or two from a
    laptop (median depth under RGBDFrame's 3 cm); generation stopped there until it drew the
    frame again. The redrawn frame reads back; frame 1234 keeps its first draw."""
    from priorpose.data.generate import _render_one, redraw_seed
    from priorpose.errors import InvalidInputError
    from priorpose.synth import render_scene, sample_scene

    cfg = synthnocs_config("train", frames=3000)
    first = sample_scene(frame_seed(cfg.seed, "train", 1235), cfg.intrinsics, split="train",
                         n_objects=cfg.n_objects, n_distractors=cfg.n_distractors)
    with pytest.raises(InvalidInputError, match="closer than any depth camera"):
        render_scene(first, cfg.depth_noise(), nthreads=1)
    assert redraw_seed(cfg.seed, "train", 1235, 0) == frame_seed(cfg.seed, "train", 1235)
    assert redraw_seed(cfg.seed, "train", 1235, 1) != redraw_seed(cfg.seed, "train", 1235, 0)
    split = tmp_path / "train"
    assert _render_one((cfg, str(split), 1235)) == (1235, 1)
    assert _render_one((cfg, str(split), 1234)) == (1234, 0)
    refs = nf.list_frames(tmp_path)
    assert len(refs) == 2
    for ref in refs:
        fr = nf.read_frame(ref)  # the depth passes RGBDFrame's checks
        assert float(np.median(fr.frame.depth[fr.frame.depth > 0])) > 0.1
        assert fr.labeled_objects
