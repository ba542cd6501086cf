"""Grasp selection: mink IK on the MuJoCo robot model, checked with Pinocchio.

For each candidate (best planner score first, both hand orientations about the approach
axis) the planner solves, with mink, the pre-grasp (10 cm back along the approach), three
waypoints of the straight approach, the grasp, and the lift (grasp + 15 cm up). Every solved
configuration is then checked with Pinocchio:

- forward kinematics of the TCP frame against the target (position 2 mm, orientation 2 deg);
- joint limits (the URDF's);
- collisions (coal, via a pinocchio ``GeometryModel``): every robot collision mesh against the
  table box and the *estimated* shapes of the other objects (cylinders for bottles, cans and
  bowls, cylinder + box for mugs, the tight box otherwise), and the arm and palm (not the
  fingers, which are meant to touch it) against the target's estimated shape. The planner
  only knows the estimated poses, never the simulator's meshes.

The first candidate that passes is executed; otherwise the failure reason of the best attempt
is reported (``no_candidate``, ``ik_failed``, ``collision``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mink
import numpy as np
import pinocchio as pin
from pick_robot import RobotDescription, mujoco_robot_spec, pinocchio_models

from priorpose.core import ObjectPose
from priorpose.grasp import GraspCandidate

__all__ = ["Plan", "GraspPlanner"]

PREGRASP_M = 0.10
LIFT_M = 0.15
_R_Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # maps a cylinder's z onto obj y


@dataclass
class Plan:
    ok: bool
    reason: str = ""
    candidate: GraspCandidate | None = None
    # joint waypoints (n_arm,) in order: pre-grasp, approach..., grasp; then lift
    approach_path: list[np.ndarray] = field(default_factory=list)
    lift_path: list[np.ndarray] = field(default_factory=list)
    tried: int = 0


def _rot_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


class GraspPlanner:
    """IK (mink) + validation (Pinocchio) for one robot and a world model of estimated poses."""

    def __init__(self, robot: RobotDescription, max_candidates: int = 24) -> None:
        self.robot = robot
        self.max_candidates = max_candidates
        self.mj_model = mujoco_robot_spec(robot, actuated=False).compile()
        self.config = mink.Configuration(self.mj_model)
        self.frame_task = mink.FrameTask(robot.tcp_frame, "body", position_cost=1.0,
                                         orientation_cost=1.0, lm_damping=1e-3)
        self.posture_task = mink.PostureTask(self.mj_model, cost=1e-2)
        self.limits = [mink.ConfigurationLimit(self.mj_model)]
        self.pin_model, self.geom_model_robot = pinocchio_models(robot)
        self.pin_data = self.pin_model.createData()
        self.tcp_id = self.pin_model.getFrameId(robot.tcp_frame)
        self.n_robot_geoms = self.geom_model_robot.ngeoms

    # ----------------------------------------------------------------- world model
    def set_world(self, poses_world: list[ObjectPose], target: int) -> None:
        """Collision world: the table (z <= 0) and the estimated objects (world frame)."""
        import coal

        gm = self.geom_model_robot.clone()
        env: list[tuple[int, bool]] = []  # (geom id, is_target)

        def add(name, shape, T, is_target):
            gid = gm.addGeometryObject(pin.GeometryObject(name, 0, 0, pin.SE3(T[:3, :3], T[:3, 3]),
                                                          shape))
            env.append((gid, is_target))

        T_table = np.eye(4)
        T_table[:3, 3] = [0.3, 0.0, -0.02]
        add("table", coal.Box(1.4, 1.4, 0.04), T_table, False)
        for k, p in enumerate(poses_world):
            if not p.ok:
                continue
            T = p.T_cam_from_obj  # world frame here
            h = p.size / 2
            if p.category in ("bottle", "can", "bowl", "mug"):
                r = h[2] if p.category == "mug" else max(h[0], h[2])
                cx = -h[0] + h[2] if p.category == "mug" else 0.0
                Tc = T.copy()
                Tc[:3, :3] = T[:3, :3] @ _R_Z_TO_Y
                Tc[:3, 3] = T[:3, :3] @ [cx, 0, 0] + T[:3, 3]
                add(f"obj{k}_body", coal.Cylinder(r, 2 * h[1]), Tc, k == target)
                hl = 2 * h[0] - 2 * h[2]
                if p.category == "mug" and hl > 0.005:
                    Th = T.copy()
                    Th[:3, 3] = T[:3, :3] @ [h[0] - hl / 2, 0, 0] + T[:3, 3]
                    add(f"obj{k}_handle", coal.Box(hl, 1.6 * h[1], 0.02), Th, k == target)
            else:
                add(f"obj{k}_box", coal.Box(*p.size), T, k == target)
        finger_joints = {self.pin_model.getJointId(n) for n in self.robot.finger_joints}
        base_frames = {self.pin_model.getFrameId(n) for n in self.robot.base_links}
        for i in range(self.n_robot_geoms):
            g = self.geom_model_robot.geometryObjects[i]
            for gid, is_target in env:
                if is_target and g.parentJoint in finger_joints:
                    continue
                if gid == env[0][0] and g.parentFrame in base_frames:
                    continue
                gm.addCollisionPair(pin.CollisionPair(i, gid))
        self.geom_model = gm
        self.geom_data = pin.GeometryData(gm)

    # ----------------------------------------------------------------- checks
    def full_q(self, q_arm: np.ndarray, finger: float) -> np.ndarray:
        return np.concatenate([q_arm, [finger, finger]])

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        """``(4, 4)`` T_world_from_tcp by Pinocchio forward kinematics."""
        pin.forwardKinematics(self.pin_model, self.pin_data, q)
        pin.updateFramePlacements(self.pin_model, self.pin_data)
        return self.pin_data.oMf[self.tcp_id].homogeneous

    def check(self, q: np.ndarray, T_target: np.ndarray) -> str:
        """'' if q reaches T_target within limits without collision, else the reason."""
        T = self.tcp_pose(q)
        if (np.linalg.norm(T[:3, 3] - T_target[:3, 3]) > 2e-3
                or _rot_angle(T[:3, :3].T @ T_target[:3, :3]) > np.radians(2.0)):
            return "ik_failed"
        lo, hi = self.pin_model.lowerPositionLimit, self.pin_model.upperPositionLimit
        if np.any(q < lo - 1e-6) or np.any(q > hi + 1e-6):
            return "ik_failed"
        if pin.computeCollisions(self.pin_model, self.pin_data, self.geom_model, self.geom_data,
                                 q, True):
            return "collision"
        return ""

    # ----------------------------------------------------------------- IK
    def solve_ik(self, T_target: np.ndarray, q0: np.ndarray, iters: int = 300) -> np.ndarray:
        """mink differential IK from ``q0`` (full q) towards T_world_from_tcp = T_target."""
        self.config.update(q0.copy())
        self.frame_task.set_target(mink.SE3.from_matrix(T_target))
        dt = 0.05
        for _ in range(iters):
            v = mink.solve_ik(self.config, [self.frame_task, self.posture_task], dt, "daqp",
                              damping=1e-3, limits=self.limits)
            self.config.integrate_inplace(v, dt)
            err = self.frame_task.compute_error(self.config)
            if np.linalg.norm(err[:3]) < 2e-4 and np.linalg.norm(err[3:]) < 2e-3:
                break
        return self.config.q.copy()

    def _planner_score(self, c: GraspCandidate) -> float:
        # prefer approaching away from the base (reachable) and from above
        p = c.position
        radial = np.array([p[0], p[1], 0.0]) / max(np.hypot(p[0], p[1]), 1e-9)
        return c.score + 0.6 * float(c.approach @ radial) - 0.3 * float(c.approach[2])

    def plan(self, candidates_world: list[GraspCandidate], q_start: np.ndarray) -> Plan:
        """Pick the first candidate (best first) whose whole path is feasible."""
        if not candidates_world:
            return Plan(False, "no_candidate")
        self.posture_task.set_target(q_start)
        ranked = sorted(candidates_world, key=lambda c: -self._planner_score(c))
        R_home = self.tcp_pose(q_start)[:3, :3]
        reasons = []
        tried = 0
        for c in ranked[: self.max_candidates]:
            shoulder = np.array([0.0, 0.0, 0.333])
            if np.linalg.norm(c.position - shoulder) > 0.95:
                reasons.append("no_candidate")
                continue
            variants = [c, c.flipped()]
            variants.sort(key=lambda v: _rot_angle(R_home.T @ v.T_cam_from_grasp[:3, :3]))
            for v in variants:
                tried += 1
                reason, approach, lift = self._plan_one(v, q_start)
                if not reason:
                    return Plan(True, "", v, approach, lift, tried)
                reasons.append(reason)
        order = ("collision", "ik_failed", "no_candidate")
        reason = next((r for r in order if r in reasons), "no_candidate")
        return Plan(False, reason, tried=tried)

    def _plan_one(self, c: GraspCandidate, q_start: np.ndarray):
        robot = self.robot
        open_w = min(robot.finger_open, c.width / 2 + 0.012)
        T_grasp = c.T_cam_from_grasp
        targets = [c.pregrasp(PREGRASP_M - s) for s in np.linspace(0, PREGRASP_M, 4)]
        q = q_start.copy()
        path = []
        for T in targets:
            q = self.solve_ik(T, q)
            q[-2:] = open_w
            reason = self.check(q, T)
            if reason:
                return reason, [], []
            path.append(q[: robot.n_arm].copy())
        lift = []
        q_closed = q.copy()
        q_closed[-2:] = max(c.width / 2 - 0.003, 0.0)
        for dz in (0.05, 0.10, LIFT_M):
            T = T_grasp.copy()
            T[2, 3] += dz
            q_closed = self.solve_ik(T, q_closed)
            q_closed[-2:] = max(c.width / 2 - 0.003, 0.0)
            reason = self.check(q_closed, T)
            if reason == "ik_failed":
                return reason, [], []
            lift.append(q_closed[: robot.n_arm].copy())
        return "", path, lift
