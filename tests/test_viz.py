"""Overlays: fixed category colours, dashed ground truth, legend, labels that do not collide."""

from __future__ import annotations

import numpy as np
import pytest

from priorpose.core import CameraIntrinsics, ObjectPose
from priorpose.geometry.rotations import rotation_about_axis
from priorpose.viz import CATEGORY_COLORS, draw_grasp, draw_model_points, draw_poses
from priorpose.viz.colors import category_color
from priorpose.viz.labels import LABEL_BG, draw_title, overlap_area, place_labels

K = CameraIntrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
BLACK = np.zeros((480, 640, 3), np.uint8)


def _pose(cat: str, x: float, score: float = 0.9) -> ObjectPose:
    return ObjectPose(cat, rotation_about_axis("y", 0.4), [x, 0.0, 0.8], [0.12, 0.1, 0.09],
                      score=score)


def _count(img: np.ndarray, rgb) -> int:
    return int(np.all(img == np.array(rgb, np.uint8), axis=-1).sum())


def test_a_category_keeps_its_colour_whatever_its_place_in_the_list():
    mug, bowl = _pose("mug", -0.15), _pose("bowl", 0.15)
    a = draw_poses(BLACK, K, [mug, bowl], legend=False)
    b = draw_poses(BLACK, K, [bowl, mug], legend=False)
    for cat in ("mug", "bowl"):
        assert _count(a, CATEGORY_COLORS[cat]) > 200
        assert _count(a, CATEGORY_COLORS[cat]) == _count(b, CATEGORY_COLORS[cat])
    assert category_color("teapot") == category_color("teapot")
    assert category_color("teapot") not in CATEGORY_COLORS.values()
    # the shape picture uses the same colour (shaded by depth: the nearest points are full)
    pts = np.random.default_rng(0).uniform(-0.4, 0.4, (400, 3))
    shapes = draw_model_points(BLACK, K, [mug], [pts])
    assert _count(shapes, CATEGORY_COLORS["mug"]) > 0


def _edge_coverage(img: np.ndarray, pose: ObjectPose, rgb) -> float:
    """Fraction of the pixels along the box's first edge that have colour ``rgb``."""
    uv = K.project(pose.box_corners_cam())
    a, b = uv[0], uv[1]
    n = int(np.linalg.norm(b - a))
    ts = np.linspace(0.1, 0.9, max(n, 2))
    pix = np.round(a + (b - a) * ts[:, None]).astype(int)
    hits = [np.any(np.all(img[v - 1:v + 2, u - 1:u + 2] == rgb, axis=-1)) for u, v in pix]
    return float(np.mean(hits))


def test_ground_truth_is_dashed_and_the_estimate_solid():
    mug = _pose("mug", 0.0)
    col = CATEGORY_COLORS["mug"]
    solid = _edge_coverage(draw_poses(BLACK, K, [mug], legend=False), mug, col)
    dashed = _edge_coverage(draw_poses(BLACK, K, [], gt=[mug], legend=False), mug, col)
    assert solid > 0.95
    assert 0.35 < dashed < 0.85


def test_legend_and_labels_are_drawn_on_a_dark_background():
    mug = _pose("mug", 0.0, score=0.87)
    with_legend = draw_poses(BLACK + 120, K, [mug], gt=[mug])
    without = draw_poses(BLACK + 120, K, [mug], gt=[mug], legend=False)
    # the legend: a dark box in a corner (estimate, ground truth, axes)
    diff = np.any(with_legend != without, axis=-1)
    ys, xs = np.nonzero(diff)
    assert diff.sum() > 2000 and (xs.max() < 320 or xs.min() > 320) and (ys.max() < 240 or ys.min() > 240)
    assert _count(with_legend, LABEL_BG) > _count(without, LABEL_BG) > 300  # label + legend boxes
    # no legend without anything to explain
    assert np.array_equal(draw_poses(BLACK, K, []), BLACK)


def test_labels_do_not_overlap_each_other_or_the_legend():
    anchors = [(300, 200, 360, 260)] * 6 + [(0, 0, 40, 40)]
    sizes = [(80, 18)] * 7
    legend = (0, 0, 150, 60)
    rects = place_labels(anchors, sizes, 640, 480, avoid=[legend])
    for i, r in enumerate(rects):
        assert 0 <= r[0] and r[2] <= 640 and 0 <= r[1] and r[3] <= 480
        assert r[2] - r[0] == 80 and r[3] - r[1] == 18
        assert overlap_area(r, legend) == 0
        for s in rects[:i]:
            assert overlap_area(r, s) == 0, (r, s)
    # the first label sits right above its object
    assert rects[0] == (300, 180, 380, 198)


def test_labels_name_category_and_score_by_default():
    # two objects at nearly the same place: their labels are placed apart (compare two images)
    a, b = _pose("mug", 0.0, 0.87), _pose("can", 0.005, 0.5)
    img = draw_poses(BLACK, K, [a, b], legend=False)
    only_a = draw_poses(BLACK, K, [a], legend=False)
    assert _count(img, LABEL_BG) > 1.8 * _count(only_a, LABEL_BG)


def test_title_bar_and_grasp_drawing():
    titled = draw_title(BLACK + 50, "shapes at the estimated poses " * 6)
    assert titled.shape[1] == 640 and titled.shape[0] > 480 + 40  # wrapped onto two lines
    assert np.all(titled[-480:] == 50)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.6]
    img = draw_grasp(BLACK, K, T, width=0.06)
    assert img.shape == BLACK.shape and _count(img, (255, 255, 255)) > 30
    # the finger pads are at +-width/2 along the grasp y axis (camera y here): rows
    # 239.5 +- 25 at the TCP, +- 26.6 at the palm 36 mm behind it
    rows = np.nonzero(np.all(img == 255, axis=-1).any(axis=1))[0]
    assert rows.min() == pytest.approx(239.5 - 26.6, abs=3)
    assert rows.max() == pytest.approx(239.5 + 26.6, abs=3)
    labelled = draw_grasp(BLACK, K, T, width=0.06, label="side 0.8")
    assert _count(labelled, LABEL_BG) > 200


def test_object_pose_repr_is_one_short_line():
    p = _pose("mug", 0.1).replace(extras={"nocs": np.zeros((1024, 3)), "model_points": np.ones((1024, 3))})
    r = repr(p)
    assert "\n" not in r and len(r) < 200
    assert r.startswith("ObjectPose('mug', ok, t=(+0.100, +0.000, +0.800) m, size=(0.120, 0.100, 0.090) m")
    assert "angle=22.9°" in r and "score=0.90" in r and "extras=[nocs, model_points]" in r
    # an older backend's extras["model_points"] is read as the reconstruction
    assert r.endswith("extras=[nocs, model_points], reconstruction=1024 pts)")
    f = ObjectPose.failure("can", "too_few_points", "12 valid depth pixels")
    assert repr(f) == "ObjectPose('can', too_few_points: 12 valid depth pixels, score=0.00)"
