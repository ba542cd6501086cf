"""Execute a planned pick in MuJoCo physics with joint position control, and judge it.

The arm tracks joint waypoints (linear interpolation of the position targets), the fingers
open to the planned width, close with a force-limited position actuator, and the arm lifts.
Success: the target rose >= 5 cm and touches both fingers at the end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from pick_planner import Plan
from pick_robot import RobotDescription
from pick_scene import TableScene

__all__ = ["PickResult", "execute_pick"]

LIFT_SUCCESS_M = 0.05


@dataclass(frozen=True)
class PickResult:
    success: bool
    reason: str  # "" or "slipped"
    lift_m: float
    sim_time_s: float


class _Recorder:
    def __init__(self, model: mujoco.MjModel, out_dir: Path, every: int) -> None:
        self.out_dir, self.every, self.k, self.renderer = out_dir, every, 0, None
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            self.renderer = mujoco.Renderer(model, 480, 640)
        except Exception as e:  # no GL context available: keep simulating, say why
            print(f"[record] cannot create a MuJoCo renderer ({type(e).__name__}: {e}); "
                  "try MUJOCO_GL=osmesa or MUJOCO_GL=egl. Continuing without frames.")
        out_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, data: mujoco.MjData, step: int) -> None:
        if self.renderer is None or step % self.every:
            return
        from PIL import Image

        self.renderer.update_scene(data, camera="scene_cam")
        Image.fromarray(self.renderer.render()).save(self.out_dir / f"frame_{self.k:04d}.png")
        self.k += 1


def execute_pick(model: mujoco.MjModel, scene: TableScene, robot: RobotDescription, plan: Plan,
                 q_home: np.ndarray, record_dir: Path | None = None) -> PickResult:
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
    rec = _Recorder(model, record_dir, 25) if record_dir is not None else None
    step = 0
    dt = model.opt.timestep
    open_w = min(robot.finger_open, plan.candidate.width / 2 + 0.012)

    arm_dof = [model.jnt_dofadr[model.joint(j).id] for j in robot.arm_joints]

    def step_once():
        nonlocal step
        mujoco.mj_step(model, data)
        if rec is not None:
            rec(data, step)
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
    run(q, plan.approach_path[0], robot.finger_open, open_w, 1.0)
    q = plan.approach_path[0]
    for q_next in plan.approach_path[1:]:
        run(q, q_next, open_w, open_w, 0.3)
        q = q_next
    sq = robot.finger_squeeze
    run(q, q, open_w, sq, 0.8)  # close: force-limited squeeze
    for q_next in plan.lift_path:
        run(q, q_next, sq, sq, 0.4)
        q = q_next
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
    return PickResult(ok, "" if ok else "slipped", lift, step * dt)
