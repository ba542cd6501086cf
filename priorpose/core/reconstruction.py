"""A backend's reconstruction of one object instance: its shape in the pose's NOCS frame.

Convention: the points are in the canonical (NOCS) frame of the
:class:`~priorpose.core.pose.ObjectPose` that carries them, in NOCS units: origin at the
centre of the instance's tight box, extents ``size / ||size||``; that pose places them in the
camera frame by ``p_cam = ||s|| R p_nocs + t`` (:meth:`Reconstruction.to_cam`).

A backend hands it over as ``ObjectPose(..., reconstruction=Reconstruction(points))``; the
refiners (:mod:`priorpose.refine`), the viewer and the tracker read ``pose.reconstruction``.
Backends written before this type put the points in ``extras["model_points"]``; an
:class:`ObjectPose` made with such an entry and no reconstruction reads it as one
(:meth:`Reconstruction.from_extras`, ``source="extras"``), so they keep working.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from priorpose.checks import check_shape

if TYPE_CHECKING:
    from priorpose.core.pose import ObjectPose

__all__ = ["Reconstruction", "LEGACY_EXTRAS_KEY"]

#: the extras key backends used for the reconstruction before :class:`Reconstruction`
LEGACY_EXTRAS_KEY = "model_points"


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Points on the reconstructed surface of one instance.

    Attributes:
        points_nocs: ``(M, 3)`` float, the pose's NOCS frame (module docstring); kept as given
            (a network's float32 stays float32). Rows with NaN or inf are allowed and left out
            by :meth:`finite_points`.
        source: who made it: the backend's name (``"priorpose"``), ``"extras"`` for an
            ``extras["model_points"]`` entry, or empty.

    >>> r = Reconstruction(np.array([[0.0, 0.0, 0.5], [np.nan, 0.0, 0.0]]), source="demo")
    >>> r.n_points, r.finite_points(min_points=1).tolist()
    (2, [[0.0, 0.0, 0.5]])
    """

    points_nocs: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_nocs)
        check_shape(pts, "M 3", name="reconstruction points_nocs", dtype="float")
        object.__setattr__(self, "points_nocs", pts)

    @property
    def n_points(self) -> int:
        """``M``."""
        return int(self.points_nocs.shape[0])

    def finite_points(self, min_points: int = 4) -> np.ndarray | None:
        """``(K, 3)`` float64, the finite rows; None when fewer than ``min_points``."""
        p = np.asarray(self.points_nocs, dtype=np.float64)
        p = p[np.all(np.isfinite(p), axis=1)]
        return p if len(p) >= min_points else None

    def to_cam(self, pose: ObjectPose) -> np.ndarray:
        """``(M, 3)`` the points placed in the camera frame (m) by ``pose``
        (``||s|| R p + t``)."""
        return pose.nocs_to_cam(self.points_nocs)

    def copy(self) -> Reconstruction:
        """A copy with its own array."""
        return Reconstruction(self.points_nocs.copy(), self.source)

    @classmethod
    def from_extras(cls, extras: dict[str, Any]) -> Reconstruction | None:
        """The reconstruction of an older backend's ``extras["model_points"]`` (``(M, 3)``
        NOCS), or None when the entry is missing or is not an ``(M, 3)`` float array (such an
        entry was always ignored by the refiners; it still is)."""
        mp = extras.get(LEGACY_EXTRAS_KEY)
        if mp is None:
            return None
        if not (isinstance(mp, np.ndarray) and mp.dtype.kind == "f"):
            try:
                mp = np.asarray(mp, dtype=np.float64)
            except (TypeError, ValueError):
                return None
        if mp.ndim != 2 or mp.shape[1] != 3:
            return None
        return cls(mp, "extras")
