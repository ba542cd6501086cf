"""Implausible input is refused with a message naming the file and the likely mistake."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from priorpose.cli import main
from priorpose.core import CameraIntrinsics, RGBDFrame
from priorpose.errors import InvalidInputError

K = CameraIntrinsics(300.0, 300.0, 31.5, 23.5, 64, 48)


@pytest.fixture
def files(tmp_path):
    Image.fromarray(np.full((48, 64, 3), 100, np.uint8)).save(tmp_path / "c.png")
    Image.fromarray(np.full((48, 64), 700, np.uint16)).save(tmp_path / "d.png")
    Image.fromarray(np.full((48, 64), 70, np.uint8)).save(tmp_path / "d8.png")
    Image.fromarray(np.full((48, 64), 0.7, np.float32)).save(tmp_path / "dm.tiff")
    (tmp_path / "trunc.png").write_bytes((tmp_path / "c.png").read_bytes()[:60])
    (tmp_path / "text.png").write_text("not an image")
    return tmp_path


@pytest.mark.parametrize("color,depth,match", [
    ("trunc.png", "d.png", r"trunc\.png .*truncated or corrupt"),
    ("text.png", "d.png", r"text\.png is not an image"),
    ("c.png", "text.png", r"text\.png is not an image.*depth"),
    ("c.png", "d8.png", r"d8\.png is 8-bit"),
    ("d.png", "c.png", r"are colour and depth swapped"),
    ("c.png", "missing.png", r"file not found: .*missing\.png"),
])
def test_bad_image_files_name_the_file_and_the_mistake(files, color, depth, match):
    with pytest.raises(InvalidInputError, match=match):
        RGBDFrame.from_files(files / color, files / depth, K)


def test_float_depth_files_are_metres_and_integer_files_millimetres(files):
    assert RGBDFrame.from_files(files / "c.png", files / "dm.tiff", K).depth[0, 0] == \
        pytest.approx(0.7)
    assert RGBDFrame.from_files(files / "c.png", files / "d.png", K).depth[0, 0] == \
        pytest.approx(0.7)


@pytest.mark.parametrize("scale,match", [(1e-6, "closer than any depth camera"),
                                         (1e4, "millimetres passed as metres")])
def test_depth_in_the_wrong_units_is_refused_with_the_fitting_scale(scale, match):
    depth = np.full((48, 64), 0.7 * scale, np.float32)
    with pytest.raises(InvalidInputError, match=match):
        RGBDFrame(np.zeros((48, 64, 3), np.uint8), depth, K)


@pytest.mark.parametrize("change,match", [
    ({"fx": "577.5"}, "fx must be a number"),
    ({"fx": True}, "fx must be a number"),
    ({"fx": 1e-9}, "implausible"),
    ({"fy": float("inf")}, "finite"),
    ({"cx": float("nan")}, "finite"),
    ({"cy": 5000.0}, "far outside"),
    ({"width": 64.5}, "whole number"),
])
def test_implausible_intrinsics_are_refused(tmp_path, change, match):
    d = {"fx": 300.0, "fy": 300.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, **change}
    with pytest.raises(InvalidInputError, match=match):
        CameraIntrinsics(**d)
    path = tmp_path / "k.json"
    path.write_text(json.dumps(d))
    with pytest.raises(InvalidInputError, match=rf"k\.json: .*{match}"):
        CameraIntrinsics.load(path)


def test_cli_prints_one_line_and_debug_shows_the_traceback(files, capsys):
    args = ["predict", "--color", str(files / "trunc.png"), "--depth", str(files / "d.png"),
            "--intrinsics", "camera25", "--config", "priorpose", "--out", str(files / "o")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "trunc.png" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(InvalidInputError):
        main(["--debug", *args])


def test_a_size_outside_the_category_range_is_not_ok_and_the_range_is_configurable(tmp_path):
    from priorpose import Detection, PoseEstimator
    from priorpose.core import PoseStatus
    from priorpose.synth import render_scene, sample_scene

    r = render_scene(sample_scene(5, split="test", n_objects=1, n_distractors=0,
                                  categories=["mug"]))
    obj = next(o for o in r.objects if not o.is_distractor)
    det = [Detection(r.instance_mask == obj.instance_id, "mug")]
    ok = PoseEstimator.from_config("priorpose").predict(r.frame, det)[0]
    assert ok.ok
    narrow = PoseEstimator.from_config("priorpose", size_ranges={"mug": [0.5, 1.0]})
    bad = narrow.predict(r.frame, det)[0]
    assert bad.status is PoseStatus.IMPLAUSIBLE_SIZE and "outside the plausible range" in \
        bad.message
    np.testing.assert_array_equal(bad.translation, ok.translation)  # the values are kept
    off = PoseEstimator.from_config("priorpose", size_ranges={"mug": None})
    assert off.predict(r.frame, det)[0].ok
    from priorpose.errors import ConfigError

    with pytest.raises(ConfigError, match="size_ranges"):
        PoseEstimator.from_config("priorpose", size_ranges={"mug": [1.0, 0.5]})


def test_prior_size_range_defaults_and_round_trips(tmp_path):
    from priorpose.core import CategoryPrior

    pts = np.random.default_rng(0).normal(size=(64, 3))
    assert CategoryPrior("can", pts).size_range_m == (0.04, 0.6)
    assert CategoryPrior("teapot", pts).size_range_m is None
    p = CategoryPrior("teapot", pts, size_range_m=(0.1, 0.5))
    p.save(tmp_path / "t.npz")
    assert CategoryPrior.load(tmp_path / "t.npz").size_range_m == (0.1, 0.5)
    CategoryPrior("can", pts, size_range_m=None).save(tmp_path / "c.npz")
    assert CategoryPrior.load(tmp_path / "c.npz").size_range_m is None
