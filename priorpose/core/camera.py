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

# Plausible focal lengths, in units of the image's longer side (px / px).
_MIN_FOCAL = 0.05
_MAX_FOCAL = 50.0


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
        for k in ("fx", "fy", "cx", "cy", "width", "height"):
            v = getattr(self, k)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.number)):
                raise InvalidInputError(f"intrinsics {k} must be a number, got {v!r} "
                                        f"({type(v).__name__})")
        for k in ("width", "height"):
            v = getattr(self, k)
            if not float(v).is_integer() or int(v) <= 0:
                raise InvalidInputError(f"image {k} must be a positive whole number of pixels, "
                                        f"got {v!r}")
            object.__setattr__(self, k, int(v))
        for k in ("fx", "fy", "cx", "cy"):
            v = float(getattr(self, k))
            if not np.isfinite(v):
                raise InvalidInputError(f"intrinsics {k} must be finite, got {v}")
            object.__setattr__(self, k, v)
        side = max(self.width, self.height)
        for k in ("fx", "fy"):
            f = getattr(self, k)
            # pinhole focal lengths of real cameras are ~0.3-3 image widths (fisheye ~0.25)
            if not (_MIN_FOCAL * side <= f <= _MAX_FOCAL * side):
                raise InvalidInputError(
                    f"focal length {k}={f:g} px is implausible for a {self.width}x{self.height} "
                    f"image (expected {_MIN_FOCAL * side:g} to {_MAX_FOCAL * side:g} px): are "
                    "the intrinsics for this image size, in pixels (not mm or normalised)?")
        for k, n in (("cx", self.width), ("cy", self.height)):
            c = getattr(self, k)
            if not (-n <= c <= 2 * n):
                raise InvalidInputError(
                    f"principal point {k}={c:g} px is far outside the {self.width}x"
                    f"{self.height} image: are the intrinsics for this image size?")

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
    def from_spec(cls, spec: CameraIntrinsics | str | Path) -> CameraIntrinsics:
        """Intrinsics from a value, a preset name (``"camera25"``, ``"real275"``) or a JSON
        file (:meth:`load`)."""
        if isinstance(spec, CameraIntrinsics):
            return spec
        presets = {"camera25": cls.camera25, "real275": cls.real275}
        if isinstance(spec, str) and spec in presets:
            return presets[spec]()
        if not isinstance(spec, (str, Path)):
            raise InvalidInputError(f"intrinsics must be CameraIntrinsics, a preset name "
                                    f"{sorted(presets)} or a JSON file, got {type(spec).__name__}")
        if not Path(spec).exists():
            raise InvalidInputError(f"intrinsics {str(spec)!r} is neither a preset "
                                    f"{sorted(presets)} nor an existing JSON file")
        return cls.load(spec)

    @classmethod
    def load(cls, path: str | Path) -> CameraIntrinsics:
        """Read an intrinsics JSON file in one of three layouts.

        - priorpose's own (what :meth:`save` writes): ``fx, fy, cx, cy, width, height``;
        - ``K`` (the 3x3 matrix as nested rows), ``width``, ``height``;
        - Open3D's ``PinholeCameraIntrinsic`` (``o3d.io.write_pinhole_camera_intrinsic``):
          ``width``, ``height`` and ``intrinsic_matrix``, the 3x3 matrix as 9 numbers in
          column-major order (``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``).

        Raises:
            InvalidInputError: the file is missing, not JSON, or in none of the layouts
                (the message names the file and the keys it lacks).
        """
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InvalidInputError(f"cannot read intrinsics from {path}: {e}") from e
        if not isinstance(d, dict):
            raise InvalidInputError(f"intrinsics file {path} must hold a JSON object, got "
                                    f"{type(d).__name__}")
        try:
            if "K" in d and "width" in d and "height" in d:
                return cls.from_matrix(np.asarray(d["K"], dtype=np.float64), d["width"],
                                       d["height"])
            if "intrinsic_matrix" in d and "width" in d and "height" in d:
                m = np.asarray(d["intrinsic_matrix"], dtype=np.float64).reshape(-1)
                if m.size != 9:
                    raise InvalidInputError(f"intrinsic_matrix (Open3D layout) must hold 9 "
                                            f"numbers in column-major order, got {m.size}")
                return cls.from_matrix(m.reshape(3, 3, order="F"), d["width"], d["height"])
            missing = {"fx", "fy", "cx", "cy", "width", "height"} - set(d)
            if missing:
                raise InvalidInputError(
                    f"lacks keys {sorted(missing)} (or K, width, height; or Open3D's "
                    "intrinsic_matrix, width, height)")
            return cls(d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"])
        except (InvalidInputError, ValueError, TypeError) as e:
            raise InvalidInputError(f"intrinsics file {path}: {e}") from None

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
