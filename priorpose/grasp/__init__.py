"""Category-level grasp candidates from estimated object poses (pure numpy).

Convention (the grasp frame, shared by every function here):
    origin   the tool centre point (TCP), midway between the two finger pads;
    +z       the approach axis: the direction in which the gripper moves onto the object;
    +y       the closing axis: the fingers move along +/- y towards the TCP;
    +x       = y x z, completing a right-handed frame.
This is the frame of the Franka Panda's ``panda_hand_tcp`` link, so a candidate's
``T_cam_from_grasp`` (or ``T_world_from_grasp`` after :func:`to_world`) is directly an IK target
for that frame. A parallel gripper is symmetric under a half turn about z; use
:meth:`GraspCandidate.flipped` to get the other, equivalent hand orientation.

Example:
    >>> import numpy as np
    >>> from priorpose.core import ObjectPose
    >>> from priorpose.grasp import Gripper, grasp_candidates
    >>> size = np.array([0.066, 0.12, 0.066])
    >>> pose = ObjectPose("can", np.eye(3), np.array([0.0, 0.0, 0.6]), size)
    >>> cands = grasp_candidates(pose, Gripper.panda())
    >>> {c.label for c in cands}
    {'side'}
    >>> bool(all(c.width <= 0.08 for c in cands))
    True
"""

from priorpose.grasp.candidate import GraspCandidate, to_world
from priorpose.grasp.gripper import Gripper
from priorpose.grasp.templates import (
    GRASP_TEMPLATES,
    MAX_UPWARD,
    GraspTemplate,
    grasp_candidates,
    template_grasps,
)

__all__ = [
    "Gripper",
    "GraspCandidate",
    "GraspTemplate",
    "GRASP_TEMPLATES",
    "MAX_UPWARD",
    "grasp_candidates",
    "template_grasps",
    "to_world",
]
