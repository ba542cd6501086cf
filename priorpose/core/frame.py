"""An RGB-D frame: colour, metric depth and the camera that took them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from priorpose.checks import check_shape
from priorpose.core.camera import CameraIntrinsics
from priorpose.errors import InvalidInputError

__all__ = ["RGBDFrame", "decode_encoded_depth", "depth_is_valid", "mask_window",
           "ENCODED_DEPTH_MISSING"]

# Depth beyond this (in metres) almost certainly means millimetres were passed as metres.
_MAX_PLAUSIBLE_DEPTH_M = 20.0
# Median depth below this (metres) is closer than depth cameras measure (~0.1 m at best).
_MIN_PLAUSIBLE_DEPTH_M = 0.03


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


def depth_is_valid(depth: np.ndarray) -> np.ndarray:
    """Bool of ``depth``'s shape: True where a depth value (m) is measured, finite and positive
    (0 or NaN marks missing depth). For a window of a frame, ``depth_is_valid(frame.depth[w])``
    reads only the window."""
    return np.isfinite(depth) & (depth > 0)


def mask_window(mask: np.ndarray) -> tuple[slice, slice] | None:
    """``(rows, cols)`` slices of the box of a ``(H, W)`` bool mask's True pixels (None when
    there are none). Everything outside is False, so per-pixel work on a mask reads only
    ``image[window]``: ``np.nonzero(mask[window])`` plus the window's start gives the full
    image's ``np.nonzero(mask)``, in the same (row-major) order.

    >>> m = np.zeros((4, 5), bool); m[1, 2] = m[2, 3] = True
    >>> mask_window(m)
    (slice(1, 3, None), slice(2, 4, None))
    """
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if rows.size == 0:
        return None
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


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
        median = float(np.median(valid)) if valid.size else 1.0
        if median > _MAX_PLAUSIBLE_DEPTH_M:
            raise InvalidInputError(
                f"median depth is {median:.1f} m: this looks like millimetres passed as "
                f"metres; divide by 1000 or pass depth_scale=1000 (median {median / 1e3:.3g} m "
                f"then), or depth_scale=10000 for 0.1 mm units ({median / 1e4:.3g} m)"
            )
        if median < _MIN_PLAUSIBLE_DEPTH_M:
            raise InvalidInputError(
                f"median depth is {median:.2g} m: closer than any depth camera measures; "
                "the depth looks scaled down once too often (e.g. metres divided by "
                f"depth_scale=1000: multiply by 1000 for a median of {median * 1e3:.3g} m)"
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
        """``(H, W)`` bool, True where depth is finite and positive (:func:`depth_is_valid`)."""
        return depth_is_valid(self.depth)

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
        depth_scale: float | None = None,
    ) -> RGBDFrame:
        """Read a colour image and a depth image.

        ``depth_scale`` is the depth file's units per metre; None takes 1000 for integer images
        (uint16 millimetres, the RealSense/NOCS convention) and 1 for float images (metres,
        e.g. a 32-bit TIFF). A 3-channel encoded depth image (NOCS style) is decoded by
        :func:`decode_encoded_depth` (32001 is missing depth).

        Raises:
            InvalidInputError: a file is missing or unreadable (named), the colour file is a
                single-channel 16-bit image (colour and depth swapped?), the depth file is
                8-bit (it cannot hold millimetres), or the two images differ in size.
        """
        from priorpose.core.images import as_rgb, read_image

        color = read_image(color_path, "colour image (RGB PNG/JPEG)")
        depth = read_image(depth_path, "depth image (uint16 PNG in mm, or float TIFF in m)")
        if color.ndim == 2 and color.dtype != np.uint8:
            raise InvalidInputError(
                f"colour image {color_path} is a single-channel {color.dtype} image, which is "
                f"what a depth image looks like: are colour and depth swapped?")
        color = as_rgb(color)
        if depth.ndim == 3:
            if depth.dtype != np.uint8 or depth.shape[-1] < 3:
                raise InvalidInputError(f"depth image {depth_path} has {depth.shape[-1]} "
                                        f"channels of {depth.dtype}; expected one uint16 channel")
            depth = decode_encoded_depth(depth[..., :3])
        elif depth.dtype == np.uint8:
            raise InvalidInputError(
                f"depth image {depth_path} is 8-bit: it cannot hold depth in millimetres "
                "(at most 255 mm). Save depth as a 16-bit PNG (mm) or a float TIFF (m); an "
                "8-bit file is usually a visualisation of depth, not depth")
        if color.shape[:2] != depth.shape[:2]:
            raise InvalidInputError(
                f"colour image {color_path} is {color.shape[1]}x{color.shape[0]} but depth "
                f"image {depth_path} is {depth.shape[1]}x{depth.shape[0]}: the depth must be "
                "registered (aligned) to the colour camera, pixel for pixel")
        if depth_scale is None:
            depth_scale = 1.0 if np.issubdtype(depth.dtype, np.floating) else 1000.0
        return cls.from_arrays(color, depth, intrinsics, depth_scale=depth_scale)
