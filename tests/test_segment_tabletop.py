"""The tabletop segmenter on rendered scenes: every object is found whole, and the table is the
lowest of the large planes (a laptop's base close to the camera is not taken for it)."""

from __future__ import annotations

import numpy as np
import pytest

from priorpose import CameraIntrinsics
from priorpose.errors import ConfigError, InvalidInputError
from priorpose.segment.tabletop import TabletopSegmenter
from priorpose.synth import DepthNoise, render_scene, sample_scene

CAM = CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240)


def _best_overlap(dets, gt_mask: np.ndarray) -> float:
    """The largest fraction of ``gt_mask`` one detection covers."""
    return max((float((d.mask & gt_mask).sum()) / gt_mask.sum() for d in dets), default=0.0)


@pytest.fixture(scope="module")
def laptop_scene():
    # val scene 41: a laptop close to the camera, 49k of the 77k pixels; its base (1.5-2 cm
    # high) holds about as many depth points as the visible table
    r = render_scene(sample_scene(41, CAM, split="val"), DepthNoise(), nthreads=1)
    laptop = next(o for o in r.objects if o.category == "laptop")
    return r, r.instance_mask == laptop.instance_id


def test_a_large_laptop_is_found_whole(laptop_scene):
    r, laptop = laptop_scene
    assert laptop.sum() > 0.5 * laptop.size
    found = TabletopSegmenter().segment(r.frame)
    assert _best_overlap(found, laptop) > 0.95
    # the objects are found on the true table: none of the table is a detection
    table = r.instance_mask == 0
    assert all((d.mask & table).sum() < 0.05 * d.mask.sum() for d in found)


def test_without_the_lower_plane_step_the_laptop_base_is_taken_for_the_table(laptop_scene):
    """The check above can fail: with the step off (no lower plane holds enough points) the
    largest plane is the laptop's base, and the laptop is cut to its lid."""
    r, laptop = laptop_scene
    off = TabletopSegmenter(max_step=0.0).segment(r.frame)
    assert _best_overlap(off, laptop) < 0.5


def test_every_object_of_an_ordinary_scene_is_found():
    r = render_scene(sample_scene(3, CAM, split="val"), DepthNoise(), nthreads=1)
    found = TabletopSegmenter().segment(r.frame)
    for o in r.objects:
        if o.n_pixels >= 400:
            assert _best_overlap(found, r.instance_mask == o.instance_id) > 0.8, o.category


def test_bad_input_and_parameters_raise_typed_errors():
    with pytest.raises(InvalidInputError, match="RGBDFrame"):
        TabletopSegmenter().segment(np.zeros((4, 4)))
    with pytest.raises(ConfigError, match="min_step_share must be a number >= 0"):
        TabletopSegmenter(min_step_share=float("nan"))
    with pytest.raises(ConfigError, match="max_step_turn_deg must be in"):
        TabletopSegmenter(max_step_turn_deg=-5.0)
    with pytest.raises(ConfigError, match="plane_threshold must be a positive number"):
        TabletopSegmenter(plane_threshold=0.0)
    with pytest.raises(ConfigError, match="min_height .* must be below max_height"):
        TabletopSegmenter(min_height=0.7)
