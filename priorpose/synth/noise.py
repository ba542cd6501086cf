"""A depth-sensor noise model for synthetic depth (structured-light / ToF style).

Applied in this order with a seeded generator: Gaussian noise with standard deviation
``std_base + std_z2 * z**2`` (m, z in m), dropout of pixels next to depth discontinuities,
holes in random elliptical blobs, then quantization to ``quantization`` m. Missing depth is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from priorpose.errors import InvalidInputError

__all__ = ["DepthNoise"]


@dataclass(frozen=True)
class DepthNoise:
    """Depth noise parameters.

    Attributes:
        std_base: noise standard deviation at z = 0 (m).
        std_z2: growth of the standard deviation with depth squared (1/m).
        edge_threshold: a jump larger than this (m) between 4-neighbours marks a depth edge.
        edge_dropout: probability that a pixel on (or 1 px from) a depth edge loses its depth.
        n_holes: mean number of hole blobs per frame (Poisson).
        hole_radius_px: (min, max) semi-axis of a hole blob, pixels.
        quantization: depth step (m); 0 disables quantization.
    """

    std_base: float = 0.0005
    std_z2: float = 0.0015
    edge_threshold: float = 0.02
    edge_dropout: float = 0.5
    n_holes: float = 3.0
    hole_radius_px: tuple[float, float] = (2.0, 8.0)
    quantization: float = 0.001

    def __post_init__(self) -> None:
        for k in ("std_base", "std_z2", "edge_threshold", "n_holes", "quantization"):
            if getattr(self, k) < 0:
                raise InvalidInputError(f"DepthNoise.{k} must be >= 0, got {getattr(self, k)}")
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise InvalidInputError(f"DepthNoise.edge_dropout must be in [0, 1], got {self.edge_dropout}")

    @classmethod
    def none(cls) -> DepthNoise:
        """No noise at all (exact raycast depth)."""
        return cls(0.0, 0.0, 0.02, 0.0, 0.0, (2.0, 8.0), 0.0)

    @classmethod
    def heavy(cls) -> DepthNoise:
        """A poor sensor: large noise, frequent edge dropout and many big holes."""
        return cls(0.001, 0.006, 0.01, 0.9, 12.0, (4.0, 20.0), 0.001)

    def std_at(self, z: np.ndarray) -> np.ndarray:
        """The noise standard deviation (m) at depth ``z`` (m)."""
        return self.std_base + self.std_z2 * np.asarray(z) ** 2

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Return a noisy copy of ``depth`` ``(H, W)`` float32 metres (0 = missing)."""
        d = np.asarray(depth, dtype=np.float64).copy()
        valid = d > 0
        if self.std_base > 0 or self.std_z2 > 0:
            d[valid] += rng.standard_normal(int(valid.sum())) * self.std_at(d[valid])
        if self.edge_dropout > 0:
            edges = np.zeros_like(valid)
            dx = np.abs(np.diff(d, axis=1)) > self.edge_threshold
            dy = np.abs(np.diff(d, axis=0)) > self.edge_threshold
            edges[:, 1:] |= dx
            edges[:, :-1] |= dx
            edges[1:] |= dy
            edges[:-1] |= dy
            edges = ndimage.binary_dilation(edges)
            d[edges & (rng.random(d.shape) < self.edge_dropout)] = 0.0
        n = int(rng.poisson(self.n_holes)) if self.n_holes > 0 else 0
        if n:
            H, W = d.shape
            vv, uu = np.mgrid[0:H, 0:W]
            for _ in range(n):
                cu, cv = rng.uniform(0, W), rng.uniform(0, H)
                a, b = rng.uniform(*self.hole_radius_px, size=2)
                u0, u1 = int(max(cu - a - 1, 0)), int(min(cu + a + 2, W))
                v0, v1 = int(max(cv - b - 1, 0)), int(min(cv + b + 2, H))
                sub = ((uu[v0:v1, u0:u1] - cu) / a) ** 2 + ((vv[v0:v1, u0:u1] - cv) / b) ** 2 <= 1
                d[v0:v1, u0:u1][sub] = 0.0
        if self.quantization > 0:
            d = np.round(d / self.quantization) * self.quantization
        d[(d < 0) | ~valid] = 0.0
        return d.astype(np.float32)
