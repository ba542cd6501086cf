"""The result for one object: a similarity transform from NOCS to the camera, and a size.

Convention: ``p_cam = ||s|| * R @ p_nocs + t`` (column vectors), ``R`` in SO(3) rotates the
NOCS canonical frame into the OpenCV camera frame, ``t`` is the position of the NOCS origin
(the centre of the tight box) in metres, and ``s`` are the metric extents of the tight box
along the object's canonical x, y, z axes (metres).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from priorpose.checks import check_shape
from priorpose.core.reconstruction import LEGACY_EXTRAS_KEY, Reconstruction
from priorpose.errors import InvalidInputError

__all__ = ["PoseStatus", "ObjectPose"]


class PoseStatus(enum.StrEnum):
    """Why a pose is (or is not) available."""

    OK = "ok"
    TOO_FEW_POINTS = "too_few_points"
    EMPTY_MASK = "empty_mask"
    UNKNOWN_CATEGORY = "unknown_category"
    BACKEND_FAILED = "backend_failed"
    IMPLAUSIBLE_SIZE = "implausible_size"


_BOX_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
)


@dataclass(frozen=True, eq=False, repr=False)
class ObjectPose:
    """The estimate for one detection.

    Attributes:
        category: category name.
        rotation: ``(3, 3)`` R, NOCS frame to camera frame.
        translation: ``(3,)`` t in metres, camera frame.
        size: ``(3,)`` metric extents (m) of the tight box along canonical x, y, z.
        score: confidence in [0, 1] (the detection score unless the backend says otherwise).
        status: :class:`PoseStatus`; the pose fields are only meaningful when ``ok``.
        message: a human-readable reason when the status is not ``ok``.
        extras: backend-specific outputs, e.g. ``"nocs"`` ``(N, 3)`` predicted NOCS of the
            observed points, ``"reliability"`` ``(N,)``, ``"timings_ms"``, ``"refine"``.
        reconstruction: the backend's reconstruction of the instance (points in this pose's
            NOCS frame, :class:`~priorpose.core.reconstruction.Reconstruction`), or None.
            A pose made without one but with an older backend's ``extras["model_points"]``
            ``(M, 3)`` reads that entry as its reconstruction (``source="extras"``).
    """

    category: str
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    size: np.ndarray = field(default_factory=lambda: np.zeros(3))
    score: float = 1.0
    status: PoseStatus = PoseStatus.OK
    message: str = ""
    extras: dict[str, Any] = field(default_factory=dict)
    reconstruction: Reconstruction | None = None

    def __post_init__(self) -> None:
        R = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64)
        s = np.asarray(self.size, dtype=np.float64)
        check_shape(R, "3 3", name="rotation")
        check_shape(t, "3", name="translation")
        check_shape(s, "3", name="size")
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "size", s)
        object.__setattr__(self, "status", PoseStatus(self.status))
        if self.reconstruction is None and LEGACY_EXTRAS_KEY in self.extras:
            object.__setattr__(self, "reconstruction", Reconstruction.from_extras(self.extras))
        elif self.reconstruction is not None and not isinstance(self.reconstruction,
                                                                Reconstruction):
            raise InvalidInputError(f"reconstruction must be a Reconstruction or None, got "
                                    f"{type(self.reconstruction).__name__}")
        problem = self.problem()
        if problem is not None:
            raise InvalidInputError(problem)

    def __repr__(self) -> str:
        """One line: category, status, t (m), size (m), rotation angle, score, extras' keys and
        the reconstruction's point count.

        >>> ObjectPose("mug", np.eye(3), [0.0, -0.05, 0.7], [0.12, 0.09, 0.1], score=0.9)
        ObjectPose('mug', ok, t=(+0.000, -0.050, +0.700) m, size=(0.120, 0.090, 0.100) m, \
angle=0.0°, score=0.90)
        """
        if not self.ok:
            why = f": {self.message}" if self.message else ""
            return f"ObjectPose({self.category!r}, {self.status.value}{why}, score={self.score:.2f})"
        t = ", ".join(f"{v:+.3f}" for v in self.translation)
        s = ", ".join(f"{v:.3f}" for v in self.size)
        angle = np.degrees(np.arccos(np.clip((np.trace(self.rotation) - 1) / 2, -1.0, 1.0)))
        extras = f", extras=[{', '.join(self.extras)}]" if self.extras else ""
        rec = self.reconstruction
        shape = f", reconstruction={rec.n_points} pts" if rec is not None else ""
        return (f"ObjectPose({self.category!r}, ok, t=({t}) m, size=({s}) m, angle={angle:.1f}°, "
                f"score={self.score:.2f}{extras}{shape})")

    def problem(self) -> str | None:
        """Why this ok pose is not a valid pose (None when it is, or when it is not ok).

        The rule every ok pose obeys: finite rotation, translation and size, a proper rotation
        (``R^T R = I`` within 1e-4, ``det R > 0``) and a non-negative size. Checked when a pose
        is made and again by the estimator after each plugin stage, since the arrays can be
        changed in place.
        """
        if self.status is not PoseStatus.OK:
            return None
        R, t, s = self.rotation, self.translation, self.size
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(s).all()):
            return "an ok pose must have finite rotation, translation, size"
        # on Python floats: numpy's per-call cost on 3x3 arrays is most of a tracked frame's
        # validation (the tolerance is np.allclose(R^T R, I, atol=1e-4)'s: atol + 1e-5 |I|)
        (a, b, c), (d, e, f), (g, h, i) = R.tolist()
        cols = ((a, d, g), (b, e, h), (c, f, i))
        for p in range(3):
            for q in range(p, 3):
                dot = cols[p][0] * cols[q][0] + cols[p][1] * cols[q][1] + cols[p][2] * cols[q][2]
                eye = 1.0 if p == q else 0.0
                if not abs(dot - eye) <= 1e-4 + 1e-5 * eye:
                    return "rotation must be a proper rotation matrix (R^T R = I, det 1)"
        if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0:
            return "rotation must be a proper rotation matrix (R^T R = I, det 1)"
        if (s < 0).any():
            return f"size must be non-negative, got {s}"
        return None

    def copy(self) -> ObjectPose:
        """A copy whose arrays, extras dict and reconstruction are the copy's own."""
        rec = self.reconstruction
        return replace(self, rotation=self.rotation.copy(), translation=self.translation.copy(),
                       size=self.size.copy(), extras=dict(self.extras),
                       reconstruction=None if rec is None else rec.copy())

    @classmethod
    def failure(cls, category: str | None, status: PoseStatus, message: str,
                score: float = 0.0) -> ObjectPose:
        """A pose-less result explaining why no pose was estimated."""
        return cls(category or "unknown", np.eye(3), np.zeros(3), np.zeros(3), score,
                   status, message)

    @classmethod
    def from_sRT(cls, category: str, sRT: np.ndarray, extents: np.ndarray,
                 score: float = 1.0) -> ObjectPose:
        """The pose of a NOCS box: ``sRT`` ``(4, 4)`` (scale folded in) and NOCS ``extents``
        ``(3,)``, as in results pickles; the inverse of :meth:`to_sRT` with
        ``extents = size / ||size||``.

        ``R = sR / cbrt(det sR)``, ``size = cbrt(det sR) * extents``. A block with
        ``det sR <= 0`` (how failed predictions are stored, with zero scale) gives a
        ``backend_failed`` failure.

        >>> p = ObjectPose("can", np.eye(3), [0, 0, 1.0], [0.06, 0.12, 0.06])
        >>> q = ObjectPose.from_sRT("can", p.to_sRT(), p.size / p.scale)
        >>> bool(np.allclose(q.size, p.size) and np.allclose(q.translation, p.translation))
        True
        """
        sRT = np.asarray(sRT, dtype=np.float64)
        det = float(np.linalg.det(sRT[:3, :3]))
        if not det > 1e-12:
            return cls.failure(category, PoseStatus.BACKEND_FAILED,
                               "no pose (zero-scale box)", score)
        scale = np.cbrt(det)
        return cls(category, sRT[:3, :3] / scale, sRT[:3, 3],
                   scale * np.asarray(extents, dtype=np.float64), float(score))

    @property
    def ok(self) -> bool:
        return self.status is PoseStatus.OK

    @property
    def scale(self) -> float:
        """``||s||``: the factor from NOCS units to metres."""
        return float(np.linalg.norm(self.size))

    @property
    def T_cam_from_obj(self) -> np.ndarray:
        """``(4, 4)`` rigid transform from the metric object frame to the camera frame."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.translation
        return T

    def to_sRT(self, scale: float | None = None) -> np.ndarray:
        """``(4, 4)`` similarity ``[[scale R, t], [0, 1]]`` from NOCS coordinates to the camera
        frame (NOCS ``RTs``, results pickles); :meth:`from_sRT` reads it back.

        Args:
            scale: the NOCS-to-metre factor folded into the rotation block; None (the
                default) takes :attr:`scale` ``= ||size||``. A NOCS label's own ``scale``
                differs from ``||size||`` by under a percent for the real models
                (:mod:`priorpose.data.nocs_format`), so ground truth passes its label's.

        >>> ObjectPose("can", np.eye(3), [0, 0, 1.0], [0.3, 0.4, 0.0]).to_sRT()[:3].tolist()
        [[0.5, 0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.0], [0.0, 0.0, 0.5, 1.0]]
        """
        T = self.T_cam_from_obj
        T[:3, :3] *= self.scale if scale is None else scale
        return T

    @property
    def sRT(self) -> np.ndarray:
        """``(4, 4)`` :meth:`to_sRT` with ``scale = ||size||``."""
        return self.to_sRT()

    def nocs_to_cam(self, points_nocs: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` NOCS points to ``(N, 3)`` camera-frame points (m)."""
        return self.scale * np.asarray(points_nocs) @ self.rotation.T + self.translation

    def cam_to_nocs(self, points_cam: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` camera-frame points (m) to ``(N, 3)`` NOCS coordinates."""
        return (np.asarray(points_cam) - self.translation) @ self.rotation / max(self.scale, 1e-12)

    def box_corners_cam(self) -> np.ndarray:
        """``(8, 3)`` corners of the metric tight box in the camera frame (m).

        Corner ``i`` has signs ``(sx, sy, sz)`` = bits of ``i`` (x slowest), times size / 2.
        """
        return (_BOX_SIGNS * self.size / 2) @ self.rotation.T + self.translation

    def replace(self, **changes: Any) -> ObjectPose:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable summary (extras reduced to their entries made of scalars and
        dicts of them, nested or not; arrays, the reconstruction among them, are left out)."""
        extras = {k: v for k, v in self.extras.items() if _is_plain(v)}
        return {
            "category": self.category,
            "status": self.status.value,
            "message": self.message,
            "score": self.score,
            "rotation": self.rotation.tolist(),
            "translation_m": self.translation.tolist(),
            "size_m": self.size.tolist(),
            "extras": extras,
        }


def _is_plain(v: Any) -> bool:
    """Whether ``v`` is a scalar (or None) or a dict of such values, nested to any depth."""
    if isinstance(v, dict):
        return all(isinstance(k, str) and _is_plain(x) for k, x in v.items())
    return v is None or isinstance(v, (int, float, str, bool))
