"""The tracking example writes a video of a tracked rendered sequence and its per-frame log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from priorpose import CameraIntrinsics

imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("imageio_ffmpeg")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tracking"


def test_track_video_writes_the_video_and_stable_ids(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    import track_video

    camera = tmp_path / "camera.json"
    CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240).save(camera)
    summary = track_video.run(track_video.parse_args(
        ["--out", str(tmp_path / "out"), "--frames", "3", "--objects", "2",
         "--camera", str(camera), "--detect-every", "2"]))
    video = Path(summary["video"])
    assert video == tmp_path / "out" / "tracking.mp4"
    with imageio.get_reader(video) as reader:
        images = [im for im in reader]
    assert len(images) == 3 and images[0].shape == (240, 320, 3)
    lines = [json.loads(s) for s in (tmp_path / "out" / "tracks.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in lines] == [0, 1, 2]
    ids = [sorted(o["track_id"] for o in r["objects"]) for r in lines]
    assert ids[0] == ids[1] == ids[2] == summary["track_ids"] and ids[0]
    assert {o["mode"] for o in lines[1]["objects"]} == {"tracked"}
    for r in lines:  # both category objects are tracked, each by one track, within 5 cm
        found = [o for o in r["objects"] if o["object_category"] not in (None, "distractor")]
        assert len(found) == len({o["object_id"] for o in found}) == 2
        assert all(o["translation_error_cm"] < 5 for o in found)
