"""A grasp candidate: a TCP pose, an opening width and where it came from."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["GraspCandidate", "to_world"]

_HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])


def _check_rigid(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    check_shape(T, "4 4", name=name)
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
            and np.allclose(T[3], [0, 0, 0, 1])):
        raise InvalidInputError(f"{name} must be a rigid 4x4 transform (rotation + translation)")
    return T


@dataclass(frozen=True, eq=False)
class GraspCandidate:
    """One grasp for a parallel gripper, expressed in some reference frame (camera or world).

    Convention: the grasp frame has its origin at the TCP (between the finger pads), +z the
    approach axis and +y the closing axis (see :mod:`priorpose.grasp`).

    Attributes:
        T_cam_from_grasp: ``(4, 4)`` pose of the grasp frame in the reference frame. After
            :func:`to_world` the reference frame is the world (the attribute keeps its name;
            read it as ``T_ref_from_grasp``); ``frame`` says which.
        width: ``()`` the object's extent between the fingers (m); open wider than this.
        approach: ``(3,)`` unit approach direction in the reference frame (= z column).
        score: heuristic preference in [0, 1] (higher first).
        label: the template family: ``"side"``, ``"rim"``, ``"handle"``, ``"body"``, ``"top"``,
            ``"edge"``.
        category: the object's category.
        frame: ``"cam"`` or ``"world"``.
    """

    T_cam_from_grasp: np.ndarray
    width: float
    approach: np.ndarray
    score: float = 1.0
    label: str = ""
    category: str = ""
    frame: str = "cam"

    def __post_init__(self) -> None:
        T = _check_rigid(self.T_cam_from_grasp, "T_cam_from_grasp")
        a = np.asarray(self.approach, dtype=np.float64)
        check_shape(a, "3", name="approach")
        if not np.allclose(a, T[:3, 2], atol=1e-6):
            raise InvalidInputError("approach must equal the z column of T_cam_from_grasp")
        if not self.width >= 0:
            raise InvalidInputError(f"width must be >= 0, got {self.width}")
        object.__setattr__(self, "T_cam_from_grasp", T)
        object.__setattr__(self, "approach", a)
        object.__setattr__(self, "width", float(self.width))
        object.__setattr__(self, "score", float(self.score))

    @property
    def position(self) -> np.ndarray:
        """``(3,)`` the TCP position in the reference frame (m)."""
        return self.T_cam_from_grasp[:3, 3].copy()

    @property
    def closing_axis(self) -> np.ndarray:
        """``(3,)`` the unit closing axis (grasp-frame y) in the reference frame."""
        return self.T_cam_from_grasp[:3, 1].copy()

    def pregrasp(self, distance: float) -> np.ndarray:
        """``(4, 4)`` the grasp pose backed off ``distance`` m against the approach axis."""
        T = self.T_cam_from_grasp.copy()
        T[:3, 3] -= distance * self.approach
        return T

    def flipped(self) -> GraspCandidate:
        """The same grasp with the hand turned half a turn about the approach axis."""
        return replace(self, T_cam_from_grasp=self.T_cam_from_grasp @ _HALF_TURN_Z)


def to_world(candidates: Sequence[GraspCandidate],
             T_world_from_cam: np.ndarray) -> list[GraspCandidate]:
    """Express camera-frame candidates in the world frame.

    Args:
        candidates: candidates with ``frame == "cam"``.
        T_world_from_cam: ``(4, 4)`` rigid camera pose in the world (camera extrinsics).

    Returns:
        New candidates with ``T_world_from_grasp = T_world_from_cam @ T_cam_from_grasp``
        (stored in ``T_cam_from_grasp``), rotated approach vectors and ``frame == "world"``.
    """
    T = _check_rigid(T_world_from_cam, "T_world_from_cam")
    out = []
    for c in candidates:
        if c.frame != "cam":
            raise InvalidInputError(f"to_world expects camera-frame candidates, got {c.frame!r}")
        Tw = T @ c.T_cam_from_grasp
        out.append(replace(c, T_cam_from_grasp=Tw, approach=Tw[:3, 2].copy(), frame="world"))
    return out
