"""Shared builders for the evaluation tests."""

from __future__ import annotations

import numpy as np

from priorpose.eval import EvalRecord


def rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def srt(R: np.ndarray, t, s: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return T


BASE_R = rot("x", 20) @ rot("z", -30)
BASE_T = np.array([0.05, -0.02, 0.8])
EXT = np.array([0.6, 0.5, 0.62])  # NOCS extents (diagonal ~1)


def record(image_id, gt, pred, handle=None):
    """gt: list of (cls, sRT); pred: list of (cls, sRT, score); all with extents EXT."""
    k, p = len(gt), len(pred)
    return EvalRecord(
        image_id,
        np.array([g[0] for g in gt], dtype=np.int32),
        np.array([g[1] for g in gt]).reshape(k, 4, 4),
        np.tile(EXT, (k, 1)),
        np.ones(k, dtype=np.int32) if handle is None else np.array(handle),
        np.array([q[0] for q in pred], dtype=np.int32),
        np.array([q[1] for q in pred]).reshape(p, 4, 4),
        np.tile(EXT, (p, 1)),
        np.array([q[2] for q in pred], dtype=np.float64),
    )


def test_rot_is_a_proper_rotation():
    for axis in "xyz":
        R = rot(axis, 33)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == __import__("pytest").approx(1.0)
