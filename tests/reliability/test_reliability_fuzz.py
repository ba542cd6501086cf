"""A seeded fuzz of ``PoseEstimator.predict``: hundreds of odd frames and detection lists.

Every case either raises a :class:`~priorpose.errors.PriorPoseError` (typed, with a message)
or returns one pose per detection whose ok poses are valid, plausible, in front of the camera
and JSON-serialisable; an object's pose never depends on the other detections of the list.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from priorpose import PoseEstimator
from priorpose.core import CameraIntrinsics, Detection, PoseStatus, RGBDFrame
from priorpose.errors import PriorPoseError

N_CASES = 200


@pytest.fixture(scope="module")
def scene():
    from priorpose.synth import render_scene, sample_scene

    K = CameraIntrinsics(577.5 / 2, 577.5 / 2, 319.5 / 2, 239.5 / 2, 320, 240)
    r = render_scene(sample_scene(12, split="test", n_objects=4, n_distractors=1, intrinsics=K))
    objs = [o for o in r.objects if not o.is_distractor and o.n_pixels > 150]
    assert len(objs) >= 3
    return r, [(r.instance_mask == o.instance_id, o.category) for o in objs]


@pytest.fixture(scope="module")
def estimator():
    return PoseEstimator.from_config("priorpose")


def _mask(rng, kind, objs, shape):
    H, W = shape
    if kind == "object":
        return objs[rng.integers(len(objs))][0].copy()
    m = np.zeros(shape, bool)
    if kind == "pixel":
        m[rng.integers(H), rng.integers(W)] = True
    elif kind == "full":
        m[:] = True
    elif kind == "noise":
        m = rng.random(shape) < 0.01
    elif kind == "eroded":  # a few pixels of an object
        ys, xs = np.nonzero(objs[rng.integers(len(objs))][0])
        pick = rng.choice(len(ys), min(len(ys), int(rng.integers(1, 40))), replace=False)
        m[ys[pick], xs[pick]] = True
    elif kind == "table":  # a patch of background
        y, x = rng.integers(0, H - 20), rng.integers(0, W - 20)
        m[y:y + 20, x:x + 20] = True
    return m


def _case(rng, r, objs):
    """(frame kwargs, detections or None for the segmenter path, description)."""
    color, depth = r.frame.color.copy(), r.frame.depth.copy()
    K = r.frame.intrinsics
    what = []
    d = rng.integers(8)
    if d == 1:
        depth *= rng.choice([10.0, 1e-3, 1000.0, 0.5, 2.0])
        what.append("depth scaled")
    elif d == 2:
        y, x = rng.integers(0, depth.shape[0] - 30), rng.integers(0, depth.shape[1] - 30)
        depth[y:y + 30, x:x + 30] = rng.choice([np.nan, np.inf, -1.0, 0.0])
        what.append("depth patch")
    elif d == 3:
        depth[rng.random(depth.shape) < 0.3] = np.nan
        what.append("depth holes")
    elif d == 4:
        depth += rng.normal(0, 0.01, depth.shape).astype(np.float32)
        what.append("depth noise")
    c = rng.integers(6)
    if c == 1:
        color = color.astype(np.float32) / 255.0
        what.append("float colour")
    elif c == 2:
        color = color[..., 0]
        what.append("grey colour")
    if rng.integers(10) == 0:
        K = CameraIntrinsics(K.fx * rng.choice([0.5, 2.0]), K.fy, K.cx + 10, K.cy, K.width,
                             K.height)
        what.append("intrinsics")
    kinds = ["object"] * 6 + ["pixel", "full", "noise", "eroded", "table", "empty"]
    cats = [None, "teapot", "mug", "laptop", "bottle", "can"]
    dets = []
    for _ in range(int(rng.integers(0, 5))):
        kind = kinds[rng.integers(len(kinds))]
        m = _mask(rng, kind, objs, depth.shape)
        cat = next((c for o, c in objs if kind == "object" and np.array_equal(o, m)), None)
        if cat is None or rng.integers(6) == 0:
            cat = cats[rng.integers(1, len(cats))]
        score = float(rng.choice([1.0, 0.5, 0.01]))
        dets.append(Detection(m, cat, score))
        what.append(f"{kind}:{cat}")
    return dict(color=color, depth=depth, intrinsics=K), dets, ", ".join(what)


def _valid_ok_pose(p, prior_range):
    assert p.problem() is None
    assert p.translation[2] > 0
    assert np.all(p.size > 0)
    if prior_range is not None:
        assert prior_range[0] <= p.scale <= prior_range[1]


def test_predict_never_raises_a_foreign_error_and_ok_poses_are_valid(scene, estimator):
    r, objs = scene
    rng = np.random.default_rng(2026)
    statuses: dict[str, int] = {}
    refused = 0
    for case in range(N_CASES):
        kwargs, dets, what = _case(rng, r, objs)
        try:
            frame = RGBDFrame(**kwargs)
            poses = estimator.predict(frame, dets)
        except PriorPoseError as e:
            assert str(e), what
            refused += 1
            continue
        except Exception as e:  # pragma: no cover - the failure this test exists for
            pytest.fail(f"case {case} ({what}): foreign {type(e).__name__}: {e}")
        assert len(poses) == len(dets), what
        json.dumps([p.to_dict() for p in poses], allow_nan=False)
        for p, det in zip(poses, dets):
            statuses[p.status.value] = statuses.get(p.status.value, 0) + 1
            if not p.ok:
                assert p.message, (what, p.status)
                continue
            assert p.category == det.category
            _valid_ok_pose(p, estimator.priors[p.category].size_range_m)
        # every 6th case: each ok object alone gets the same pose (the list never matters)
        if case % 6 == 0:
            for p, det in zip(poses, dets):
                if p.ok:
                    alone = estimator.predict(frame, [det])[0]
                    assert alone.status is p.status, what
                    np.testing.assert_allclose(alone.sRT, p.sRT, atol=1e-4, err_msg=what)
    # the fuzz reaches the interesting outcomes, not only one of them
    assert statuses.get("ok", 0) > 40 and refused > 5
    for s in (PoseStatus.EMPTY_MASK, PoseStatus.TOO_FEW_POINTS, PoseStatus.UNKNOWN_CATEGORY):
        assert statuses.get(s.value, 0) > 0, statuses


def test_the_segmenter_path_is_repeatable_and_contained(scene):
    """No detections: the tabletop segmenter and the classifier decide; identical calls give
    identical results, and odd depth gives a typed error or poses, never a foreign error."""
    r, _ = scene
    est = PoseEstimator.from_config("priorpose", segmenter="tabletop", classifier="learned")
    a = est.predict(r.frame)
    b = est.predict(r.frame)
    assert len(a) == len(b) >= 2
    for p, q in zip(a, b):
        assert p.status is q.status and p.category == q.category
        np.testing.assert_array_equal(p.sRT, q.sRT)
    depth = r.frame.depth.copy()
    depth[::2] = np.nan
    for d in (depth, np.full_like(depth, np.nan), r.frame.depth * 0.5):
        try:
            poses = est.predict(RGBDFrame(r.frame.color, d, r.frame.intrinsics))
        except PriorPoseError:
            continue
        for p in poses:
            assert p.ok is False or p.problem() is None
