"""Pinhole camera intrinsics.

Convention: OpenCV camera frame (x right, y down, z forward), pixel (u, v) with u along the
image columns and v along the rows, the centre of the top-left pixel at (0, 0), metres.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["CameraIntrinsics"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a ``width x height`` image, focal lengths and centre in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise InvalidInputError(f"focal lengths must be positive, got fx={self.fx} fy={self.fy}")
        if not (int(self.width) > 0 and int(self.height) > 0):
            raise InvalidInputError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for k in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, k, float(getattr(self, k)))

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> CameraIntrinsics:
        """Build from a 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        K = np.asarray(K, dtype=np.float64)
        check_shape(K, "3 3", name="K")
        if abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], [0, 0, 1]) or abs(K[1, 0]) > 1e-9:
            raise InvalidInputError(f"K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    @classmethod
    def camera25(cls) -> CameraIntrinsics:
        """The synthetic CAMERA25 camera (NOCS), 640x480."""
        return cls(577.5, 577.5, 319.5, 239.5, 640, 480)

    @classmethod
    def real275(cls) -> CameraIntrinsics:
        """The REAL275 camera (NOCS), 640x480."""
        return cls(591.0125, 590.16775, 322.525, 244.11084, 640, 480)

    @classmethod
    def load(cls, path: str | Path) -> CameraIntrinsics:
        """Read a JSON file with keys fx, fy, cx, cy, width, height (or K, width, height)."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InvalidInputError(f"cannot read intrinsics from {path}: {e}") from e
        if "K" in d:
            return cls.from_matrix(np.asarray(d["K"]), d["width"], d["height"])
        missing = {"fx", "fy", "cx", "cy", "width", "height"} - set(d)
        if missing:
            raise InvalidInputError(f"intrinsics file {path} lacks keys {sorted(missing)}")
        return cls(d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"])

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix, float64."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points ``(N, 3)`` (m, z > 0) to pixels ``(N, 2)`` as (u, v)."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)

    def backproject(self, u: np.ndarray, v: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Lift pixels (u, v) with depth (m) to camera-frame points ``(..., 3)``."""
        z = np.asarray(depth, dtype=np.float64)
        x = (np.asarray(u, dtype=np.float64) - self.cx) * z / self.fx
        y = (np.asarray(v, dtype=np.float64) - self.cy) * z / self.fy
        return np.stack([x, y, z], -1)
