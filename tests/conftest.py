"""Shared fixtures: small frames the tests build themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from priorpose.core import CameraIntrinsics

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def small_camera() -> CameraIntrinsics:
    """A 160x120 camera (CAMERA25 intrinsics scaled by 1/4)."""
    return CameraIntrinsics(577.5 / 4, 577.5 / 4, 319.5 / 4, 239.5 / 4, 160, 120)


@pytest.fixture
def make_box_scene():
    """The :func:`box_scene` builder."""
    return box_scene


def box_scene(K: CameraIntrinsics, boxes: list[tuple[float, float, float, float]],
              table_depth: float = 0.8) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """A fronto-parallel table at ``table_depth`` with square fronto-parallel patches.

    Each box is ``(u0, v0, side_px, depth)``. Returns color, depth, masks.
    """
    depth = np.full((K.height, K.width), table_depth, np.float32)
    color = np.full((K.height, K.width, 3), 90, np.uint8)
    masks = []
    for u0, v0, side, d in boxes:
        m = np.zeros_like(depth, dtype=bool)
        m[int(v0):int(v0 + side), int(u0):int(u0 + side)] = True
        depth[m] = d
        color[m] = (200, 50, 50)
        masks.append(m)
    return color, depth, masks


@pytest.fixture(autouse=True, scope="session")
def _private_cache_dir(tmp_path_factory):
    """Sample caches of the tests go to a temporary folder, never the user's ~/.cache."""
    import os

    old = os.environ.get("PRIORPOSE_CACHE_DIR")
    os.environ["PRIORPOSE_CACHE_DIR"] = str(tmp_path_factory.mktemp("priorpose-cache"))
    yield
    if old is None:
        os.environ.pop("PRIORPOSE_CACHE_DIR", None)
    else:
        os.environ["PRIORPOSE_CACHE_DIR"] = old
