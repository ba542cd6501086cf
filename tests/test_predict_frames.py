"""``priorpose predict --frames``: JSON lines per frame from a folder or a recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from priorpose import CameraIntrinsics
from priorpose.cli import main
from priorpose.models.registry import DEFAULT_MODEL, get_model

# a 320x240 CAMERA25-like camera: the tabletop segmenter still finds the objects, 4x cheaper
CAM = CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240)


@pytest.fixture(scope="module")
def scenes():
    from priorpose.synth import render_scene, sample_scene

    return [render_scene(sample_scene(s, CAM, split="test", n_objects=2, n_distractors=0),
                         nthreads=1) for s in (3, 4)]


def _gt(rendered) -> list[np.ndarray]:
    return [o.translation for o in rendered.objects if not o.is_distractor and o.n_pixels > 400]


def _check_poses(rec: dict, rendered) -> None:
    """Every well-visible object is found, within 5 cm, by one of the frame's ok poses."""
    ts = [np.array(o["translation_m"]) for o in rec["objects"] if o["status"] == "ok"]
    for t_gt in _gt(rendered):
        assert min(np.linalg.norm(t - t_gt) for t in ts) < 0.05


def _lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_folder_stream_writes_a_record_per_frame_and_survives_a_bad_frame(scenes, tmp_path,
                                                                          capsys):
    from priorpose.data.nocs_format import write_frame

    seq = tmp_path / "seq"
    write_frame(seq, "0000", scenes[0])
    (seq / "0001_color.png").write_bytes((seq / "0000_color.png").read_bytes())  # no depth
    write_frame(seq, "0002", scenes[1])
    out = tmp_path / "out"
    rc = main(["predict", "--frames", str(seq), "--config", "priorpose", "--fps", "15",
               "--out", str(out)])
    assert rc == 1  # a frame failed
    recs = _lines(out / "frames.jsonl")
    assert [r["frame"] for r in recs] == [0, 1, 2] and [r["ok"] for r in recs] == [
        True, False, True]
    assert recs[1]["error"]["type"] == "FrameSourceError"
    assert "no depth image" in recs[1]["error"]["message"] and recs[1]["objects"] == []
    assert [r["timestamp_s"] for r in recs] == pytest.approx([0, 1 / 15, 2 / 15])
    for rec, rendered in ((recs[0], scenes[0]), (recs[2], scenes[1])):
        assert rec["intrinsics"] == {"fx": 288.75, "fy": 288.75, "cx": 159.5, "cy": 119.5,
                                     "width": 320, "height": 240}
        assert rec["files"][0].endswith("_color.png") and rec["files"][1].endswith("_depth.png")
        m = rec["estimator"]
        assert m["model"]["name"] == Path(get_model(DEFAULT_MODEL).weights.file).stem
        assert m["model"]["sha256"] == get_model(DEFAULT_MODEL).weights.sha256
        assert m["backend"]["name"] == "priorpose"
        assert len(m["model"]["sha256"]) == 64 and m["priorpose_version"]
        assert [o["detection"] for o in rec["objects"]] == list(range(len(rec["objects"])))
        for o in rec["objects"]:
            x1, y1, x2, y2 = o["box_xyxy"]
            assert 0 <= x1 <= x2 < 320 and 0 <= y1 <= y2 < 240 and o["mask_pixels"] > 0
            assert np.asarray(o["rotation"]).shape == (3, 3) and len(o["size_m"]) == 3
        assert set(rec["timings_ms"]) == {"read", "segment", "predict", "total"}
        assert rec["timings_ms"]["total"] >= rec["timings_ms"]["predict"] > 0
        _check_poses(rec, rendered)
    captured = capsys.readouterr()
    assert "3 frames, 1 failed" in captured.out and "[1] failed" in captured.err
    # the good frames alone: exit code 0
    (seq / "0001_color.png").unlink()
    assert main(["predict", "--frames", str(seq), "--config", "priorpose", "--limit", "1",
                 "--out", str(out)]) == 0
    assert len(_lines(out / "frames.jsonl")) == 1


def test_recording_stream(scenes, tmp_path):
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 is not installed (pip install "
                        "'priorpose[realsense]'; wheels for Linux and Windows x86-64 only)")
    from realsense_recording import write_recording

    colors = [r.frame.color for r in scenes]
    depths = [np.round(r.frame.depth * 1000).astype(np.uint16) for r in scenes]
    path = write_recording(tmp_path / "rec", colors, depths, color_f=CAM.fx, depth_f=CAM.fx)
    out = tmp_path / "out"
    assert main(["predict", "--frames", str(path), "--config", "priorpose",
                 "--out", str(out)]) == 0
    recs = _lines(out / "frames.jsonl")
    assert len(recs) >= 1 and all(r["ok"] for r in recs)
    for rec in recs:
        k = int(rec["files"][0].rsplit("#", 1)[1]) - 1
        assert rec["timestamp_source"] == "device"
        assert rec["intrinsics"]["width"] == 320 and rec["intrinsics"]["fx"] == CAM.fx
        _check_poses(rec, scenes[k])


def test_predict_needs_frames_or_a_frame(tmp_path, capsys):
    assert main(["predict", "--color", "c.png"]) == 1
    assert "--frames DIR|FILE.bag" in capsys.readouterr().err
    assert main(["predict", "--frames", str(tmp_path), "--color", "c.png"]) == 1
    assert "do not also pass" in capsys.readouterr().err
    assert main(["predict", "--frames", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err and len(err.strip().splitlines()) == 1
