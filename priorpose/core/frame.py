"""An RGB-D frame: colour, metric depth and the camera that took them."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from priorpose.checks import check_shape
from priorpose.core.camera import CameraIntrinsics
from priorpose.errors import InvalidInputError

__all__ = ["RGBDFrame", "decode_encoded_depth", "ENCODED_DEPTH_MISSING"]

# Depth beyond this (in metres) almost certainly means millimetres were passed as metres.
_MAX_PLAUSIBLE_DEPTH_M = 20.0


#: The value a NOCS 3-channel depth image uses for "no depth" (CAMERA25's renderer).
ENCODED_DEPTH_MISSING = 32001


def decode_encoded_depth(img: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint16 depth from a NOCS 3-channel encoded depth image as PIL reads it (RGB).

    The encoding is ``G * 256 + R`` (OpenCV's ``d[:, :, 1] * 256 + d[:, :, 2]`` of BGR), with
    :data:`ENCODED_DEPTH_MISSING` meaning missing, returned as 0. The one decoder of the
    format: :func:`priorpose.data.nocs_format.decode_depth` and
    :meth:`RGBDFrame.from_files` use it.
    """
    d = img[..., 1].astype(np.uint32) * 256 + img[..., 0].astype(np.uint32)
    d[d == ENCODED_DEPTH_MISSING] = 0
    return d.astype(np.uint16)


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One RGB-D frame.

    Attributes:
        color: ``(H, W, 3)`` uint8, RGB order.
        depth: ``(H, W)`` float32, metres along the camera z axis; 0 or NaN marks missing depth.
        intrinsics: the pinhole camera, whose width/height must equal W/H.
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        color = np.asarray(self.color)
        depth = np.asarray(self.depth)
        dims: dict[str, int] = {}
        check_shape(color, "H W 3", name="color", dims=dims)
        check_shape(depth, "H W", name="depth", dims=dims)
        if color.dtype != np.uint8:
            raise InvalidInputError(f"color must be uint8 RGB, got dtype {color.dtype}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise InvalidInputError(
                f"depth must be float metres, got dtype {depth.dtype}; for uint16 millimetre "
                "images use RGBDFrame.from_arrays(..., depth_scale=1000) or from_files"
            )
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InvalidInputError("intrinsics must be a CameraIntrinsics")
        if (self.intrinsics.height, self.intrinsics.width) != (dims["H"], dims["W"]):
            raise InvalidInputError(
                f"image is {dims['W']}x{dims['H']} but intrinsics are for "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        depth = depth.astype(np.float32, copy=False)
        if np.any(depth < 0):
            raise InvalidInputError("depth has negative values; missing depth must be 0 or NaN")
        valid = depth[np.isfinite(depth) & (depth > 0)]
        if valid.size and float(np.median(valid)) > _MAX_PLAUSIBLE_DEPTH_M:
            raise InvalidInputError(
                f"median depth is {float(np.median(valid)):.1f} m: this looks like millimetres "
                "passed as metres; divide by 1000 or pass depth_scale=1000"
            )
        object.__setattr__(self, "color", color)
        object.__setattr__(self, "depth", depth)

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    @property
    def valid_depth(self) -> np.ndarray:
        """``(H, W)`` bool, True where depth is finite and positive."""
        return np.isfinite(self.depth) & (self.depth > 0)

    @classmethod
    def from_arrays(
        cls,
        color: np.ndarray,
        depth: np.ndarray,
        intrinsics: CameraIntrinsics,
        depth_scale: float = 1.0,
    ) -> RGBDFrame:
        """Build from arrays; ``depth / depth_scale`` gives metres (1000 for uint16 mm)."""
        if depth_scale <= 0:
            raise InvalidInputError(f"depth_scale must be positive, got {depth_scale}")
        d = np.asarray(depth).astype(np.float32) / np.float32(depth_scale)
        return cls(np.asarray(color), d, intrinsics)

    @classmethod
    def from_files(
        cls,
        color_path: str | Path,
        depth_path: str | Path,
        intrinsics: CameraIntrinsics,
        depth_scale: float = 1000.0,
    ) -> RGBDFrame:
        """Read a colour image and a depth PNG (uint16; ``depth_scale`` units per metre).

        A 3-channel encoded depth image (NOCS style) is decoded by
        :func:`decode_encoded_depth` (32001 is missing depth).
        """
        from PIL import Image

        for p in (color_path, depth_path):
            if not Path(p).is_file():
                raise InvalidInputError(f"image file not found: {p}")
        color = np.asarray(Image.open(color_path).convert("RGB"))
        depth = np.asarray(Image.open(depth_path))
        if depth.ndim == 3:
            depth = decode_encoded_depth(depth)
        if depth.dtype == np.uint8:
            warnings.warn(f"depth image {depth_path} is 8-bit; expected uint16", stacklevel=2)
        return cls.from_arrays(color, depth, intrinsics, depth_scale=depth_scale)
