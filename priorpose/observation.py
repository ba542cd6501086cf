"""From a frame and a mask to what a network eats: sampled points and an image crop.

The same function serves inference (the estimator) and training (the dataset), so the two see
identical inputs. Crop rule (as the NOCS peers): a square window centred on the mask's box,
side ``(max(h, w) // 40 + 1) * 40`` pixels capped at 440 (and at the image size), shifted to
stay inside the image, resized to ``crop_size``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from priorpose.checks import check_shape
from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import depth_is_valid, mask_window
from priorpose.errors import ConfigError

__all__ = ["ObservationSpec", "ObjectObservation", "square_crop_window", "extract_observation"]


@dataclass(frozen=True)
class ObservationSpec:
    """What a backend is fed per object: the observation contract.

    A learned backend imposes the spec its network was trained with (``Backend.observation_spec``,
    owned by the model's record in :mod:`priorpose.models.registry` or its checkpoint's header);
    a backend without one takes the estimator config's ``n_points``/``crop_size``.

    The defaults are those of a backend without a spec (the estimator config's defaults).

    Attributes:
        n_points: ``N`` observed points sampled per object.
        crop_size: side ``S`` of the square RGB crop (pixels).
        outlier_factor: mask-pixel outlier removal (:func:`extract_observation`); None: off.
    """

    n_points: int = 1024
    crop_size: int = 224
    outlier_factor: float | None = None

    def __post_init__(self) -> None:
        for key in ("n_points", "crop_size"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"observation {key} must be a positive integer, got {v!r}")
        of = self.outlier_factor
        if of is not None and (isinstance(of, bool) or not isinstance(of, (int, float))
                               or not of > 1.0):
            raise ConfigError(f"observation outlier_factor must be a number > 1 or null, got {of!r}")

    def describe(self) -> str:
        """``"512 pts, 96 px"`` (plus ``", outliers > 2.5x"`` when removal is on)."""
        out = f"{self.n_points} pts, {self.crop_size} px"
        return out if self.outlier_factor is None else f"{out}, outliers > {self.outlier_factor:g}x"


@dataclass(frozen=True, eq=False)
class ObjectObservation:
    """One object's network input.

    Attributes:
        points: ``(N, 3)`` float32 observed points, camera frame, metres.
        pixels: ``(N, 2)`` int64 (u, v) image pixel of each point.
        crop: ``(S, S, 3)`` uint8 RGB crop.
        crop_index: ``(N,)`` int64 flattened index ``row * S + col`` of each point in the crop.
        window: ``(4,)`` int64 ``(x1, y1, x2, y2)`` of the square window (x2, y2 exclusive).
        n_valid: number of distinct masked pixels with valid depth (before resampling).
    """

    points: np.ndarray
    pixels: np.ndarray
    crop: np.ndarray
    crop_index: np.ndarray
    window: np.ndarray
    n_valid: int


def square_crop_window(mask: np.ndarray, max_side: int = 440,
                       box: tuple[slice, slice] | None = None) -> np.ndarray:
    """``(4,)`` ``(x1, y1, x2, y2)`` square window around a non-empty ``(H, W)`` mask (``box``:
    its :func:`~priorpose.core.frame.mask_window`, when the caller has it)."""
    H, W = mask.shape
    box = mask_window(mask) if box is None else box
    if box is None:
        raise ValueError("square_crop_window needs a mask with at least one True pixel")
    y1, y2, x1, x2 = box[0].start, box[0].stop, box[1].start, box[1].stop
    side = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, max_side, H, W)
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    top = int(np.clip(cy - side // 2, 0, H - side))
    left = int(np.clip(cx - side // 2, 0, W - side))
    return np.array([left, top, left + side, top + side], dtype=np.int64)


def extract_observation(
    color: np.ndarray,
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask: np.ndarray,
    n_points: int = 1024,
    crop_size: int = 224,
    rng: np.random.Generator | None = None,
    min_points: int = 32,
    outlier_factor: float | None = None,
) -> ObjectObservation | None:
    """Sample ``n_points`` masked depth pixels and crop the colour image.

    Args:
        color: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float metres (0 or NaN missing).
        intrinsics: the camera.
        mask: ``(H, W)`` bool.
        n_points: points to return; sampled without replacement when enough pixels are valid,
            else all valid pixels plus random repeats.
        crop_size: side S of the resized crop.
        rng: random generator (a fixed default seed when None, for deterministic inference).
        min_points: fewer valid pixels than this returns None.
        outlier_factor: drop masked pixels whose 3D point lies farther from the points' median
            than this times their median distance to it: a mask that bleeds over the object's
            silhouette picks up background depth far behind the object, which throws the
            network's centring and scale normalisation off. True object points stay within
            about 2x the median distance for compact and elongated shapes alike. None keeps
            every masked pixel.

    Returns:
        The observation, or None when fewer than ``min_points`` pixels have valid depth.
    """
    dims: dict[str, int] = {}
    check_shape(color, "H W 3", name="color", dims=dims)
    check_shape(depth, "H W", name="depth", dims=dims)
    check_shape(mask, "H W", name="mask", dims=dims)
    rng = rng if rng is not None else np.random.default_rng(0)
    box = mask_window(mask)
    if box is None:
        return None
    # the mask's box only (the same pixels, in the same order, as the whole image)
    vs, us = np.nonzero(mask[box] & depth_is_valid(depth[box]))
    vs, us = vs + box[0].start, us + box[1].start
    if outlier_factor is not None and vs.size >= max(min_points, 1):
        keep = _inliers(intrinsics.backproject(us, vs, depth[vs, us]), outlier_factor)
        vs, us = vs[keep], us[keep]
    n_valid = int(vs.size)
    if n_valid < max(min_points, 1):
        return None
    if n_valid >= n_points:
        pick = rng.choice(n_valid, n_points, replace=False)
    else:
        pick = np.concatenate([np.arange(n_valid), rng.choice(n_valid, n_points - n_valid)])
    u, v = us[pick], vs[pick]
    points = intrinsics.backproject(u, v, depth[v, u]).astype(np.float32)
    window = square_crop_window(mask, box=box)
    x1, y1, x2, _ = (int(a) for a in window)
    side = x2 - x1
    patch = color[y1 : y1 + side, x1 : x1 + side]
    crop = np.asarray(Image.fromarray(patch).resize((crop_size, crop_size), Image.BILINEAR))
    col = np.clip(((u - x1) + 0.5) * crop_size / side, 0, crop_size - 1).astype(np.int64)
    row = np.clip(((v - y1) + 0.5) * crop_size / side, 0, crop_size - 1).astype(np.int64)
    return ObjectObservation(
        points=points,
        pixels=np.stack([u, v], -1).astype(np.int64),
        crop=crop,
        crop_index=row * crop_size + col,
        window=window,
        n_valid=n_valid,
    )


def _inliers(points: np.ndarray, factor: float) -> np.ndarray:
    """``(N,)`` bool: points within ``factor`` x the median distance of the per-axis median."""
    centre = np.median(points, axis=0)
    d = np.linalg.norm(points - centre, axis=1)
    return d <= factor * max(float(np.median(d)), 1e-6)
