"""One estimator shared by several threads gives each call the result it gives alone."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from priorpose import PoseEstimator
from priorpose.core import CameraIntrinsics, Detection, pose_error

K = CameraIntrinsics(577.5 / 2, 577.5 / 2, 319.5 / 2, 239.5 / 2, 320, 240)


@pytest.fixture(scope="module")
def frames():
    from priorpose.synth import render_scene, sample_scene

    out = []
    for seed in (12, 13, 14):
        r = render_scene(sample_scene(seed, split="test", n_objects=3, n_distractors=0,
                                      intrinsics=K))
        dets = [Detection(r.instance_mask == o.instance_id, o.category) for o in r.objects
                if not o.is_distractor and o.n_pixels > 150]
        out.append((r.frame, dets))
    return out


@pytest.mark.parametrize("preset,exact", [("priorpose", True), ("default", False),
                                          ("geometric", False)])
def test_concurrent_predict_equals_serial_predict(frames, preset, exact):
    """The network is bitwise equal; ``align`` and ``geometric`` run Open3D's ICP, whose
    parallel sums are not bitwise repeatable (docs/reliability.md), so they are compared within
    0.5° / 2 mm. Before the support plane had its own generator, concurrent calls reseeded
    Open3D's process-wide RANSAC generator under each other (up to 42.5° apart)."""
    est = PoseEstimator.from_config(preset)
    serial = [est.predict(f, d) for f, d in frames]
    jobs = [frames[i % len(frames)] for i in range(8)]
    with ThreadPoolExecutor(4) as pool:
        concurrent = list(pool.map(lambda job: est.predict(*job), jobs))
    for i, got in enumerate(concurrent):
        want = serial[i % len(frames)]
        assert [p.status for p in got] == [p.status for p in want]
        for p, q in zip(got, want):
            if not p.ok:
                continue
            if exact:
                np.testing.assert_array_equal(p.sRT, q.sRT)
            else:
                r_err, t_err, _ = pose_error(p.sRT, q.sRT, symmetric=False)
                assert r_err < 0.5 and t_err < 0.2, (preset, p.category, r_err, t_err)


def test_the_support_plane_is_a_function_of_its_inputs(frames):
    """An object's table plane does not depend on the planes fitted before it or beside it
    (Open3D's RANSAC drew from one process-wide generator: the n-th object's plane depended on
    the n-1 before it, and threads changed each other's draws)."""
    import open3d as o3d

    from priorpose.core import RGBDFrame
    from priorpose.refine.support_plane import estimate_support_plane

    clean, dets = frames[0]
    # depth noise of a real sensor: RANSAC's draws then matter for the fitted plane
    noise = np.random.default_rng(0).normal(0, 0.004, clean.depth.shape).astype(np.float32)
    frame = RGBDFrame(clean.color, clean.depth + noise, clean.intrinsics)
    jobs = []
    for d in dets:
        ys, xs = np.nonzero(d.mask & frame.valid_depth)
        jobs.append((d.mask, frame.intrinsics.backproject(xs, ys, frame.depth[ys, xs])))
    alone = [estimate_support_plane(frame, m, p, seed=3) for m, p in jobs]
    assert sum(a is not None for a in alone) >= 2
    order = [i % len(jobs) for i in range(4 * len(jobs))][::-1]

    def fit(i):
        o3d.utility.random.seed(100 + i)  # someone else's use of Open3D's generator
        return estimate_support_plane(frame, *jobs[i], seed=3)

    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(fit, order))
    for i, plane in zip(order, got):
        if alone[i] is None:
            assert plane is None
        else:
            np.testing.assert_array_equal(plane.normal, alone[i].normal)
            assert plane.offset == alone[i].offset
