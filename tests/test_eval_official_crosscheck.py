"""Pins two rounding-level rules of the NOCS protocol that decide a match.

Both were found while cross-checking ``evaluate`` against the official NOCS/SPD evaluation
code; the expected values below are derived by hand from IEEE-754 arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_eval_helpers import rot, srt

from priorpose.eval import match_by_iou, pose_error


@pytest.mark.parametrize(
    ("threshold", "matched"),
    [
        # float32(0.1) = 0.100000001490116... > 0.1 in float64: a match (NumPy 1.x semantics)
        (0.1, True),
        (0.07, True),  # float32(0.07) = 0.07000000029802322 > 0.07
        # float32(0.35) = 0.3499999940395355 < 0.35: below the threshold, no match
        (0.35, False),
        (0.25, False),  # exactly representable: equal is not a match
    ],
)
def test_float32_iou_is_compared_with_the_threshold_in_float64(threshold, matched):
    v = np.float32(threshold)
    assert (float(v) > threshold) == matched  # the hand-derived premise
    overlaps = np.array([[v, 0.0]], dtype=np.float32)
    gt_m, pred_m = match_by_iou(overlaps, [threshold])
    assert int(pred_m[0, 0]) == (0 if matched else -1)
    assert int(gt_m[0, 0]) == (0 if matched else -1)


@pytest.mark.parametrize(
    ("symmetric", "deg", "scale"),
    [(True, 1, 0.2), (False, 3, 0.3)],
)
def test_rounding_cosine_above_one_is_clipped_to_zero_error(symmetric, deg, scale):
    M = srt(rot("x", deg) @ rot("z", 2 * deg), [0.1, 0.0, 0.7], s=scale)
    R = M[:3, :3] / np.cbrt(np.linalg.det(M[:3, :3]))
    if symmetric:
        y = R @ np.array([0, 1, 0])
        cos = y.dot(y) / (np.linalg.norm(y) * np.linalg.norm(y))
    else:
        cos = (np.trace(R @ R.T) - 1) / 2
    assert cos > 1  # premise: unclipped arccos would be NaN here
    theta, shift, _ = pose_error(M, M, symmetric=symmetric)
    assert theta == 0.0 and shift == 0.0
    assert not math.isnan(theta)
