"""Per-category grasp templates in the object's canonical frame, and the candidate filter.

Templates are written in the *metric object frame*: the NOCS canonical axes (y up, mug handle
along +x) with metric units, i.e. ``p_obj = ||s|| p_nocs`` and the tight box spanning
``[-s/2, s/2]``. A template maps the estimated extents ``s`` to grasps ``T_obj_from_grasp``;
:func:`grasp_candidates` then composes ``T_cam_from_grasp = T_cam_from_obj @ T_obj_from_grasp``.

Shapes are only known up to the category prior, so templates encode category knowledge as
fractions of the box (documented per template):

- ``bottle``, ``can``: rings of side grasps about the y axis (12 azimuths, evenly spaced),
  horizontal and tilted 30 degrees down, at two heights (bottles low on the body, below the
  neck; cans around the middle); width = the elliptic cross-section along the closing axis.
- ``bowl``: a ring of top-down pinches across the rim wall.
- ``mug``: side grasps of the body (the body is the ``z`` extent wide, set against the ``-x``
  side of the box) at the azimuths where the handle does not reach the palm and neither
  finger lies within 25 degrees of the handle, plus (lower-scored) handle pinches from the
  side (along ``-x``) and from above across the handle tube. The handle side comes from the
  pose: canonical ``+x``.
- ``laptop``: pinches of the base's front (``+x``) edge across its thickness, approached
  horizontally; they need the edge to be reachable from below (it overhangs the support).
- ``camera``: top grasps across the body's thin ``x`` dimension, behind the lens.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from priorpose.core.pose import ObjectPose
from priorpose.errors import InvalidInputError, UnknownCategoryError
from priorpose.grasp.candidate import GraspCandidate
from priorpose.grasp.gripper import Gripper

__all__ = ["GraspTemplate", "GRASP_TEMPLATES", "MAX_UPWARD", "template_grasps", "grasp_candidates"]

_Y = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True, eq=False)
class GraspTemplate:
    """One grasp in the metric object frame.

    Attributes:
        T_obj_from_grasp: ``(4, 4)`` TCP pose in the metric object frame.
        width: the object's extent between the fingers (m).
        depth: how far the object reaches behind the TCP towards the palm (m).
        score: the template's prior preference in [0, 1].
        label: the template family.
    """

    T_obj_from_grasp: np.ndarray
    width: float
    depth: float
    score: float
    label: str


def _frame(position: np.ndarray, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """``(4, 4)`` grasp frame with z = approach, y = closing (orthogonalised), x = y x z."""
    z = approach / np.linalg.norm(approach)
    y = closing - (closing @ z) * z
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = np.cross(y, z), y, z, position
    return T


def _ring(
    half: np.ndarray,
    heights: tuple[float, ...],
    n_azimuth: int,
    elevations_deg: tuple[float, ...],
    centre_x: float = 0.0,
    radii: tuple[float, float] | None = None,
    azimuth_ok: Callable[[float], bool] | None = None,
    score: float = 0.8,
    label: str = "side",
) -> list[GraspTemplate]:
    """Side grasps about the y axis through ``(centre_x, ., 0)``.

    Azimuth ``theta_k = 2 pi k / n`` puts the gripper on the side ``(cos, 0, sin)``; it
    approaches inwards (and down by the elevation) and closes along the horizontal tangent.
    ``heights`` are fractions of the half height; ``radii`` the (x, z) semi-axes of the body.
    """
    rx, rz = radii if radii is not None else (half[0], half[2])
    out = []
    for k in range(n_azimuth):
        th = 2 * np.pi * k / n_azimuth
        if azimuth_ok is not None and not azimuth_ok(th):
            continue
        radial = np.array([np.cos(th), 0.0, np.sin(th)])
        tangent = np.array([-np.sin(th), 0.0, np.cos(th)])
        width = 2 * float(np.hypot(rx * tangent[0], rz * tangent[2]))
        r_near = float(np.hypot(rx * radial[0], rz * radial[2]))
        for frac in heights:
            y = frac * half[1]
            for el in elevations_deg:
                e = np.radians(el)
                approach = -np.cos(e) * radial - np.sin(e) * _Y
                # how far the body reaches behind the TCP: support of the part above the TCP
                depth = r_near * np.cos(e) + max(half[1] - y, 0.0) * np.sin(e)
                pos = np.array([centre_x, y, 0.0])
                s = score * (1.0 - 0.1 * abs(frac)) * (1.0 - 0.002 * el)
                out.append(GraspTemplate(_frame(pos, approach, tangent), width, depth, s, label))
    return out


def _bottle(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    return _ring(size / 2, (-0.45, -0.15), 12, (0.0, 30.0), score=0.8)


def _can(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    return _ring(size / 2, (0.0, 0.3), 12, (0.0, 30.0), score=0.85)


def _bowl(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    half = size / 2
    wall = float(np.clip(0.08 * max(half[0], half[2]), 0.004, 0.02))
    out = []
    for k in range(12):
        th = 2 * np.pi * k / 12
        radial = np.array([np.cos(th), 0.0, np.sin(th)])
        rim = np.array([half[0] * radial[0], 0.0, half[2] * radial[2]])
        rim = rim * (1 - wall / 2 / max(np.linalg.norm(rim), 1e-9))
        pos = rim + _Y * (half[1] - 0.5 * gripper.pad_length)
        T = _frame(pos, -_Y, radial)
        out.append(GraspTemplate(T, wall, 0.5 * gripper.pad_length, 0.7, "rim"))
    return out


def _angle_to_x(th: float) -> float:
    return float(abs(np.arctan2(np.sin(th), np.cos(th))))


def _mug(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    half = size / 2
    r_body = half[2]
    cx = -half[0] + r_body  # body axis: the body is z-wide and sits against the -x side
    handle_len = max(2 * half[0] - 2 * r_body, 0.0)
    finger_sector = np.radians(25.0)

    def clear_of_handle(th: float) -> bool:
        # the handle tip (canonical +x) must not reach the palm plane, and neither finger
        # (at th +/- 90 deg) may sit within the handle's sector
        palm_ok = (half[0] - cx) * np.cos(th) < gripper.finger_depth - 0.003
        return palm_ok and all(_angle_to_x(a) > finger_sector
                               for a in (th + np.pi / 2, th - np.pi / 2))

    out = _ring(half, (0.0, 0.45), 12, (0.0, 30.0), centre_x=cx, radii=(r_body, r_body),
                azimuth_ok=clear_of_handle, score=0.75)
    if handle_len > 0.01:
        # the handle is a thin tube (~10 % of the body diameter) looping in the x-y plane
        thick = float(np.clip(0.1 * size[2], 0.004, 0.025))
        x_mid = cx + r_body + handle_len / 2
        x_tcp = max(x_mid, half[0] - gripper.finger_depth + 0.005)
        out.append(GraspTemplate(_frame(np.array([x_tcp, 0.0, 0.0]), -np.array([1.0, 0, 0]),
                                        np.array([0.0, 0, 1.0])),
                                 thick, half[0] - x_tcp, 0.4, "handle"))
        top = np.array([x_mid, 0.45 * half[1], 0.0])
        out.append(GraspTemplate(_frame(top, -_Y, np.array([0.0, 0, 1.0])), thick,
                                 0.5 * gripper.pad_length, 0.35, "handle"))
    return out


def _laptop(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    half = size / 2
    base_t = float(np.clip(0.06 * size[0], 0.008, 0.03))
    x_tcp = half[0] - 0.6 * gripper.finger_depth
    out = []
    for fz in (-0.3, 0.0, 0.3):
        pos = np.array([x_tcp, -half[1] + base_t / 2, fz * half[2]])
        T = _frame(pos, -np.array([1.0, 0, 0]), _Y)
        out.append(GraspTemplate(T, base_t, half[0] - x_tcp, 0.5, "edge"))
    return out


def _camera(size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    half = size / 2
    body_t = 0.55 * size[0]  # the lens takes the rest of the x extent
    x_body = -half[0] + body_t / 2
    out = []
    for fz in (-0.25, 0.25):
        pos = np.array([x_body, half[1] - 0.6 * gripper.pad_length, fz * half[2]])
        T = _frame(pos, -_Y, np.array([1.0, 0, 0]))
        out.append(GraspTemplate(T, body_t, 0.6 * gripper.pad_length, 0.7, "top"))
    return out


GRASP_TEMPLATES: dict[str, Callable[[np.ndarray, Gripper], list[GraspTemplate]]] = {
    "bottle": _bottle,
    "bowl": _bowl,
    "camera": _camera,
    "can": _can,
    "laptop": _laptop,
    "mug": _mug,
}


def template_grasps(category: str, size: np.ndarray, gripper: Gripper) -> list[GraspTemplate]:
    """The unfiltered template grasps of ``category`` for metric extents ``size`` ``(3,)``."""
    if category not in GRASP_TEMPLATES:
        raise UnknownCategoryError("grasp template", category, sorted(GRASP_TEMPLATES))
    size = np.asarray(size, dtype=np.float64)
    if size.shape != (3,) or not np.all(size > 0):
        raise InvalidInputError(f"size must be 3 positive extents (m), got {size}")
    return GRASP_TEMPLATES[category](size, gripper)


#: default ``max_upward`` of :func:`grasp_candidates`: sin(5 degrees), the rise of an approach
#: (along the table normal, per unit of approach) tolerated as the up axis' estimation error
MAX_UPWARD = float(np.sin(np.radians(5.0)))


def grasp_candidates(
    pose: ObjectPose,
    gripper: Gripper,
    table_normal_cam: np.ndarray | None = None,
    max_upward: float = MAX_UPWARD,
) -> list[GraspCandidate]:
    """Grasp candidates for one estimated object, in the camera frame, best first.

    Args:
        pose: an ``ok`` :class:`~priorpose.core.ObjectPose` (``p_cam = ||s|| R p_nocs + t``).
        gripper: the gripper; candidates whose width does not fit
            (``width > max_width - 2 clearance``) or whose object depth behind the TCP exceeds
            ``finger_depth - clearance / 2`` (the palm would hit the object) are dropped.
        table_normal_cam: optional ``(3,)`` normal of the support plane in the camera frame,
            pointing up (away from the table, towards free space). Candidates whose approach
            ``a`` satisfies ``a . n > max_upward`` are dropped: they would move upwards, i.e.
            come from under the table plane. Horizontal approaches (``a . n = 0``) are kept.
        max_upward: the tolerance of that test: :data:`MAX_UPWARD` (an approach may rise by
            up to 5 degrees: an estimated up axis is off by a fraction of a degree to a few,
            which tilts the horizontal side grasps of half a ring upwards by as much; with
            ``0`` a pose 0.5 degrees off lost half its side grasps).

    Returns:
        The surviving :class:`GraspCandidate` list (``frame == "cam"``), sorted by score.
    """
    if not pose.ok:
        raise InvalidInputError(f"pose is not ok ({pose.status.value}): {pose.message}")
    up = None
    if table_normal_cam is not None:
        up = np.asarray(table_normal_cam, dtype=np.float64)
        if up.shape != (3,) or not np.linalg.norm(up) > 0:
            raise InvalidInputError(f"table_normal_cam must be a non-zero (3,), got {up}")
        up = up / np.linalg.norm(up)
    T_cam_from_obj = pose.T_cam_from_obj
    out = []
    for g in template_grasps(pose.category, pose.size, gripper):
        if not gripper.fits(g.width) or g.depth > gripper.finger_depth - 0.5 * gripper.clearance:
            continue
        T = T_cam_from_obj @ g.T_obj_from_grasp
        a = T[:3, 2]
        if up is not None and float(a @ up) > max_upward + 1e-9:
            continue
        score = g.score * (1.0 - 0.2 * g.width / gripper.max_width)
        out.append(GraspCandidate(T, g.width, a.copy(), score, g.label, pose.category))
    out.sort(key=lambda c: -c.score)
    return out
