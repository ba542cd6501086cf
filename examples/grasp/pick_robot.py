"""The Franka Panda with its hand, from the ``example-robot-data`` wheel, for Pinocchio and MuJoCo.

Both libraries read the *same* URDF, so their kinematics agree (the tests check the TCP pose to
1e-6). The robot stands at the world origin, z up. The tool frame is the URDF link
``panda_hand_tcp`` (103.4 mm past the hand flange, between the finger pads): +z the approach
axis, +y the fingers' closing axis, i.e. the grasp frame of :mod:`priorpose.grasp`.

To use another robot, write a module like this one: a URDF path, its package directory, the
arm joint names, the tool frame, a home configuration and the finger joint range.
"""

from __future__ import annotations

import importlib.metadata
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

__all__ = ["RobotDescription", "panda", "mujoco_robot_spec", "pinocchio_models"]


def _erd_share() -> Path:
    """``<site-packages>/cmeel.prefix/share`` of the installed example-robot-data wheel."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as e:
        raise RuntimeError("the example needs the 'example-robot-data' package "
                           "(pip install example-robot-data)") from e
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    if not (share / "example-robot-data").is_dir():
        raise RuntimeError(f"example-robot-data is installed but {share} has no robot files")
    return share


@dataclass(frozen=True)
class RobotDescription:
    """What the example needs to know about an arm with a parallel gripper."""

    urdf_path: Path
    package_dir: Path  # what ``package://`` URIs resolve against (Pinocchio's package_dirs)
    collision_mesh_dir: Path  # STL meshes for MuJoCo (it cannot read the .dae visuals)
    arm_joints: tuple[str, ...]
    finger_joints: tuple[str, ...]
    tcp_frame: str
    base_links: tuple[str, ...]  # links resting on the table: exempt from table collisions
    finger_links: tuple[str, ...]  # may touch the grasped object
    q_home: np.ndarray = field(repr=False)
    finger_open: float = 0.04  # per finger, m
    kp_arm: tuple[float, ...] = (4500, 4500, 3500, 3500, 2000, 2000, 2000)
    kp_finger: float = 1000.0
    finger_force: float = 30.0  # N per finger
    finger_squeeze: float = -0.03  # closing target (m): beyond contact, so the force saturates

    @cached_property
    def urdf_text(self) -> str:
        return self.urdf_path.read_text()

    @property
    def n_arm(self) -> int:
        return len(self.arm_joints)


def panda() -> RobotDescription:
    """The Franka Panda + Franka Hand of example-robot-data."""
    share = _erd_share()
    root = share / "example-robot-data" / "robots" / "panda_description"
    return RobotDescription(
        urdf_path=root / "urdf" / "panda.urdf",
        package_dir=share,
        collision_mesh_dir=root / "meshes" / "collision",
        arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
        finger_joints=("panda_finger_joint1", "panda_finger_joint2"),
        tcp_frame="panda_hand_tcp",
        base_links=("panda_link0", "panda_link1"),
        finger_links=("panda_leftfinger", "panda_rightfinger"),
        # the SRDF "default" state
        q_home=np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398, 0.04, 0.04]),
    )


def mujoco_robot_spec(robot: RobotDescription, actuated: bool = True) -> mujoco.MjSpec:
    """An ``MjSpec`` of the robot compiled from the URDF, with position actuators.

    A ``<mujoco><compiler .../></mujoco>`` element is inserted into the URDF text: meshes come
    from the STL collision folder, visuals are discarded and ``fusestatic="false"`` keeps the
    fixed TCP link as a body. Robot geoms get ``contype=2, conaffinity=1`` so they collide
    with the environment (``contype=1, conaffinity=3``) but not with each other.
    """
    compiler = (f'<mujoco><compiler meshdir="{robot.collision_mesh_dir}" strippath="true" '
                'discardvisual="true" fusestatic="false" balanceinertia="true"/></mujoco>')
    text = re.sub(r"(<robot[^>]*>)", lambda m: m.group(1) + compiler, robot.urdf_text, count=1)
    spec = mujoco.MjSpec.from_string(text)
    for body in spec.bodies:
        if body.name and body.name != "world":
            body.gravcomp = 1.0
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = 2, 1
        geom.friction = [1.0, 0.005, 0.0001]
    fingers = {spec.body(n) for n in robot.finger_links}
    for geom in spec.geoms:
        if geom.parent in fingers:
            geom.condim = 4
            geom.friction = [1.5, 0.01, 0.0005]
            geom.solref = [0.005, 1.0]
    for j in spec.joints:
        # light damping: the URDF's effort limits (87 / 12 Nm) become actuator force limits
        j.armature = 0.1
        j.damping[0] = 0.5 if j.name in robot.arm_joints else 2.0
    if actuated:
        for name, kp in zip(robot.arm_joints, robot.kp_arm):
            a = spec.add_actuator(name=f"act_{name}", target=name,
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_position(kp=kp, dampratio=1.0, inheritrange=1.0)
        for name in robot.finger_joints:
            a = spec.add_actuator(name=f"act_{name}", target=name,
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_position(kp=robot.kp_finger, kv=20.0)
            a.ctrllimited = 1
            a.ctrlrange = [robot.finger_squeeze, robot.finger_open]
            a.forcelimited = 1
            a.forcerange = [-robot.finger_force, robot.finger_force]
    return spec


def pinocchio_models(robot: RobotDescription):  # -> (pin.Model, pin.GeometryModel)
    """Pinocchio kinematic and collision models of the same URDF."""
    import pinocchio as pin

    model, collision = pin.buildModelsFromUrdf(
        str(robot.urdf_path), package_dirs=[str(robot.package_dir)],
        geometry_types=pin.GeometryType.COLLISION)
    return model, collision
