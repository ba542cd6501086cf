"""Frame sources: folders of colour/depth pairs and RealSense recordings the tests write."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from priorpose import CameraIntrinsics
from priorpose.errors import FrameSourceError, InvalidInputError
from priorpose.sources import ImageSequence, RealSenseRecording, TimedFrame, open_frames

W, H = 64, 48
K = CameraIntrinsics(70.0, 72.0, 31.0, 24.5, W, H)


def _images(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``k``: random colour, uint16 depth in mm (0.5 m + k mm, a hole at the corner)."""
    rng = np.random.default_rng(k)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 500 + k, np.uint16) + rng.integers(0, 50, (H, W)).astype(np.uint16)
    depth[:4, :4] = 0
    return color, depth


def _save(color: np.ndarray, depth: np.ndarray, cpath, dpath) -> None:
    cpath.parent.mkdir(parents=True, exist_ok=True)
    dpath.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(color).save(cpath)
    Image.fromarray(depth).save(dpath)


def test_open3d_intrinsics_json_is_read_column_major(tmp_path):
    import open3d as o3d

    o3d.io.write_pinhole_camera_intrinsic(
        str(tmp_path / "o3d.json"),
        o3d.camera.PinholeCameraIntrinsic(W, H, K.fx, K.fy, K.cx, K.cy))
    assert set(json.loads((tmp_path / "o3d.json").read_text())) == {
        "width", "height", "intrinsic_matrix"}
    assert CameraIntrinsics.load(tmp_path / "o3d.json") == K
    bad = {"width": W, "height": H, "intrinsic_matrix": [1.0, 2.0]}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(InvalidInputError, match="9 numbers"):
        CameraIntrinsics.load(tmp_path / "bad.json")


def test_color_and_depth_folders_with_open3d_intrinsics(tmp_path):
    import open3d as o3d

    names = ["frame2", "frame10", "frame1"]  # natural order: 1, 2, 10
    for k, name in zip((2, 10, 1), names):
        c, d = _images(k)
        _save(c, d, tmp_path / "color" / f"{name}.jpg", tmp_path / "depth" / f"{name}.png")
    # JPEG is lossy: compare colour against what PIL reads back
    o3d.io.write_pinhole_camera_intrinsic(
        str(tmp_path / "cam.json"), o3d.camera.PinholeCameraIntrinsic(W, H, K.fx, K.fy, K.cx, K.cy))
    src = open_frames(tmp_path, intrinsics=tmp_path / "cam.json", fps=10)
    assert isinstance(src, ImageSequence) and len(src) == 3 and src.intrinsics == K
    items = list(src)
    assert [it.index for it in items] == [0, 1, 2]
    assert [Path(it.files[0]).name for it in items] == ["frame1.jpg", "frame2.jpg",
                                                                "frame10.jpg"]
    assert [it.timestamp for it in items] == [0.0, 0.1, 0.2]
    assert {it.timestamp_source for it in items} == {"fps"}
    for k, it in zip((1, 2, 10), items):
        assert it.ok and it.error is None
        _, d = _images(k)
        np.testing.assert_allclose(it.frame.depth, d.astype(np.float32) / 1000, rtol=1e-6)
        assert it.frame.intrinsics == K and it.frame.color.shape == (H, W, 3)
        assert not it.frame.valid_depth[:4, :4].any()


def test_nocs_layout_with_own_intrinsics_and_time_names(tmp_path):
    stamps = ["1305031102.175304", "1305031102.211214"]
    for k, s in enumerate(stamps):
        c, d = _images(k)
        _save(c, d, tmp_path / f"{s}_color.png", tmp_path / f"{s}_depth.png")
        Image.fromarray(np.zeros((H, W), np.uint8)).save(tmp_path / f"{s}_mask.png")  # ignored
    K.save(tmp_path / "intrinsics.json")
    items = list(open_frames(tmp_path))  # intrinsics.json found in the folder
    assert [it.timestamp for it in items] == [float(s) for s in stamps]
    assert {it.timestamp_source for it in items} == {"name"}
    for k, it in enumerate(items):
        c, d = _images(k)
        assert np.array_equal(it.frame.color, c)
        np.testing.assert_allclose(it.frame.depth, d / 1000.0, rtol=1e-6)


def test_bad_frames_are_yielded_with_their_error_and_the_stream_goes_on(tmp_path):
    K.save(tmp_path / "intrinsics.json")
    for k in range(5):
        c, d = _images(k)
        if k == 1:  # no depth partner
            Image.fromarray(c).save(tmp_path / f"{k:04d}_color.png")
            continue
        if k == 2:  # depth half the colour's size
            d = d[::2, ::2]
        _save(c, d, tmp_path / f"{k:04d}_color.png", tmp_path / f"{k:04d}_depth.png")
        if k == 3:  # a truncated colour file
            data = (tmp_path / f"{k:04d}_color.png").read_bytes()
            (tmp_path / f"{k:04d}_color.png").write_bytes(data[: len(data) // 3])
    items = list(open_frames(tmp_path))
    assert [it.ok for it in items] == [True, False, False, False, True]
    assert [it.index for it in items] == [0, 1, 2, 3, 4]
    assert isinstance(items[1].error, FrameSourceError)
    assert "no depth image" in str(items[1].error) and "0001_color.png" in str(items[1].error)
    assert "64x48" in str(items[2].error) and "32x24" in str(items[2].error)
    assert "0003_color.png" in str(items[3].error)
    with pytest.raises(InvalidInputError):
        items[3].require()
    assert items[4].require().depth.shape == (H, W)


def test_source_level_errors_are_typed_and_say_what_was_expected(tmp_path):
    with pytest.raises(FrameSourceError, match="does not exist"):
        open_frames(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrameSourceError, match=r"no colour/depth pairs .*_color\.png"):
        open_frames(tmp_path / "empty", intrinsics="camera25")
    c, d = _images(0)
    _save(c, d, tmp_path / "half" / "color" / "0.png", tmp_path / "half" / "x" / "0.png")
    with pytest.raises(FrameSourceError, match="no depth/ folder"):
        open_frames(tmp_path / "half", intrinsics="camera25")
    _save(c, d, tmp_path / "dup" / "color" / "0.png", tmp_path / "dup" / "depth" / "0.png")
    Image.fromarray(c).save(tmp_path / "dup" / "color" / "0.jpg")
    with pytest.raises(FrameSourceError, match="two images for frame '0'"):
        open_frames(tmp_path / "dup", intrinsics="camera25")
    _save(c, d, tmp_path / "nok" / "0_color.png", tmp_path / "nok" / "0_depth.png")
    with pytest.raises(FrameSourceError, match="no intrinsics"):
        open_frames(tmp_path / "nok")
    with pytest.raises(FrameSourceError, match="neither a preset"):
        open_frames(tmp_path / "nok", intrinsics="camera26")
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(FrameSourceError, match="not a RealSense recording"):
        open_frames(tmp_path / "x.txt")
    with pytest.raises(FrameSourceError, match="either a frame or an error"):
        TimedFrame(0, 0.0, "fps", ())


# --------------------------------------------------------------------------- RealSense

def _rs():
    return pytest.importorskip(
        "pyrealsense2", reason="pyrealsense2 is not installed (pip install 'priorpose[realsense]'"
        "; wheels exist for Linux and Windows x86-64 only)")


@pytest.mark.parametrize("color_format", ["rgb8", "bgr8"])
def test_realsense_recording_aligns_depth_to_colour_with_the_recorded_scale(tmp_path,
                                                                          color_format):
    _rs()
    from realsense_recording import write_recording

    rng = np.random.default_rng(0)
    colors = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
    # depth at half the colour resolution, in 0.1 mm units: 0.5 m + k mm
    depths = [np.full((24, 32), 5000 + 10 * k, np.uint16) for k in range(4)]
    path = write_recording(tmp_path / "rec", colors, depths, depth_units=1e-4,
                           color_format=color_format)
    src = open_frames(path)
    assert isinstance(src, RealSenseRecording)
    assert src.intrinsics == CameraIntrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    assert src.depth_scale == pytest.approx(1e-4)
    items = list(src)
    # librealsense 2.59's synchroniser can hold back the first frameset of a ROS1 .bag, or
    # pair its colour frame with a later depth frame: that pair is an error item, not a frame
    seen = [(it.index, it.files, None if it.ok else str(it.error)) for it in items]
    good = [it for it in items if it.ok]
    assert len(good) >= 3, f"framesets read: {seen}"
    assert all("ms apart" in str(it.error) for it in items if not it.ok), seen
    numbers = [int(it.files[0].rsplit("#", 1)[1]) for it in good]
    assert numbers == list(range(numbers[0], 5)), f"frame numbers {numbers}: {seen}"
    assert items[0].files[0].startswith(path.name)
    for it, n in zip(good, numbers):
        k = n - 1
        expect = colors[k] if color_format == "rgb8" else colors[k][..., ::-1]
        assert np.array_equal(it.frame.color, expect)
        assert it.frame.depth.shape == (48, 64)  # aligned to the colour camera
        assert np.median(it.frame.depth) == pytest.approx(0.5 + 0.001 * k, abs=1e-5)
        assert it.timestamp == pytest.approx((k + 1) / 30, abs=1e-6)
        assert it.timestamp_source == "device"
    assert [it.index for it in items] == list(range(len(items)))
    # iterating again starts over; the synchroniser may hold back the first frameset either time
    again = [int(it.files[0].rsplit("#", 1)[1]) for it in src if it.ok]
    assert again == list(range(again[0], 5)) and again[0] <= 2, f"frame numbers {again}"


def test_realsense_frames_pair_colour_and_depth_of_one_moment(tmp_path):
    """A colour stream with holes: whatever the synchroniser pairs, a returned frame's colour
    and depth are of one moment (same frame number, its depth), and a pair of two moments
    is an error item naming the gap, never a frame."""
    _rs()
    from realsense_recording import write_recording

    colors = [np.full((48, 64, 3), 10 * k, np.uint8) for k in range(8)]
    depths = [np.full((24, 32), 5000 + 10 * k, np.uint16) for k in range(8)]
    path = write_recording(tmp_path / "holes", colors, depths, depth_units=1e-4,
                           skip_color=frozenset({2, 3, 5}))
    items = list(open_frames(path))
    good = [it for it in items if it.ok]
    # how many framesets librealsense's synchroniser pairs from a stream with holes depends on
    # the machine's load (one, on a loaded 2-core machine): the property under
    # test is that every returned frame is of one moment
    assert len(good) >= 1, [(it.files, str(it.error)) for it in items]
    for it in good:
        c, d = (int(f.rsplit("#", 1)[1]) for f in it.files)
        assert c == d and c - 1 not in (2, 3, 5)
        assert int(it.frame.color[0, 0, 0]) == 10 * (c - 1)
        assert np.median(it.frame.depth) == pytest.approx(0.5 + 0.001 * (c - 1), abs=1e-5)
    for it in items:
        if not it.ok:
            assert isinstance(it.error, FrameSourceError)
            assert "ms apart" in str(it.error) or "has no colour frame" in str(it.error)


def test_realsense_errors_are_typed(tmp_path):
    _rs()
    from realsense_recording import write_recording

    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(FrameSourceError, match="cannot read .*junk.bag"):
        open_frames(tmp_path / "junk.bag")
    path = write_recording(tmp_path / "depth_only", [], [np.full((24, 32), 500, np.uint16)],
                           with_color=False)
    with pytest.raises(FrameSourceError, match="needs a z16 depth stream and a colour stream"):
        open_frames(path)
    with pytest.raises(FrameSourceError, match="carries its own intrinsics"):
        open_frames(path, intrinsics="camera25")
