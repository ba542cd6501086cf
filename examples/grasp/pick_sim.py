"""Execute a planned pick in MuJoCo physics with joint position control, and judge it.

The arm tracks joint waypoints (linear interpolation of the position targets), the fingers
open to the planned width, close with a force-limited position actuator, and the arm lifts.
Success: the target rose >= 5 cm and touches both fingers at the end.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
from pick_planner import Plan
from pick_robot import RobotDescription
from pick_scene import TableScene

__all__ = ["PickResult", "execute_pick"]

LIFT_SUCCESS_M = 0.05


class Recorder(Protocol):
    """What ``execute_pick`` tells a recorder (``pick_video.PickRecorder``)."""

    def step(self, data: mujoco.MjData, step: int, phase: str) -> None: ...

    def still(self, data: mujoco.MjData, text: str, seconds: float = 1.0) -> None: ...


@dataclass(frozen=True)
class PickResult:
    success: bool
    reason: str  # "" or "slipped"
    lift_m: float
    sim_time_s: float


def execute_pick(model: mujoco.MjModel, scene: TableScene, robot: RobotDescription, plan: Plan,
                 q_home: np.ndarray, recorder: Recorder | None = None) -> PickResult:
    """Run the pick of ``plan``; ``recorder`` gets every simulation step with its phase
    (settle, approach, close, lift, hold) and a final still with the outcome."""
    data = mujoco.MjData(model)
    n = robot.n_arm
    arm_qadr = [model.jnt_qposadr[model.joint(j).id] for j in robot.arm_joints]
    fing_qadr = [model.jnt_qposadr[model.joint(j).id] for j in robot.finger_joints]
    data.qpos[arm_qadr] = q_home[:n]
    data.qpos[fing_qadr] = robot.finger_open
    mujoco.mj_forward(model, data)
    target = scene.objects[scene.target].name
    body = model.body(target).id
    z0 = float(data.xpos[body][2])
    step = 0
    phase = "settle"
    dt = model.opt.timestep
    open_w = min(robot.finger_open, plan.candidate.width / 2 + 0.012)

    arm_dof = [model.jnt_dofadr[model.joint(j).id] for j in robot.arm_joints]

    def step_once():
        nonlocal step
        mujoco.mj_step(model, data)
        if recorder is not None:
            recorder.step(data, step, phase)
        step += 1

    def run(q_from, q_to, f_from, f_to, min_seconds):
        """Interpolate the targets (joint speed <= 0.8 rad/s), then wait for the arm to settle."""
        seconds = max(min_seconds, float(np.abs(q_to - q_from).max()) / 0.8)
        k = max(int(seconds / dt), 1)
        for i in range(k):
            a = (i + 1) / k
            a = a * a * (3 - 2 * a)  # smoothstep
            data.ctrl[:n] = (1 - a) * q_from + a * q_to
            data.ctrl[n:] = (1 - a) * f_from + a * f_to
            step_once()
        for _ in range(int(1.0 / dt)):
            if (np.abs(data.qpos[arm_qadr] - q_to).max() < 2e-3
                    and np.abs(data.qvel[arm_dof]).max() < 2e-2):
                break
            step_once()

    q = q_home[:n].copy()
    run(q, q, robot.finger_open, robot.finger_open, 0.3)  # settle
    phase = "approach"
    run(q, plan.approach_path[0], robot.finger_open, open_w, 1.0)
    q = plan.approach_path[0]
    for q_next in plan.approach_path[1:]:
        run(q, q_next, open_w, open_w, 0.3)
        q = q_next
    sq = robot.finger_squeeze
    phase = "close"
    run(q, q, open_w, sq, 0.8)  # close: force-limited squeeze
    phase = "lift"
    for q_next in plan.lift_path:
        run(q, q_next, sq, sq, 0.4)
        q = q_next
    phase = "hold"
    run(q, q, sq, sq, 0.5)  # hold
    lift = float(data.xpos[body][2]) - z0
    fingers = {model.body(b).id for b in robot.finger_links}
    touching = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if body in (b1, b2):
            other = b2 if b1 == body else b1
            if other in fingers:
                touching.add(other)
    ok = lift >= LIFT_SUCCESS_M and touching == fingers
    if recorder is not None:
        recorder.still(data, f"{'success' if ok else 'FAIL: slipped'}, lift {lift:+.3f} m")
    return PickResult(ok, "" if ok else "slipped", lift, step * dt)
