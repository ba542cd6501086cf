"""The Panda pick example: Pinocchio/MuJoCo kinematic agreement and one seeded GT pick."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mink")
pytest.importorskip("coal")
try:
    importlib.metadata.distribution("example-robot-data")
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data is not installed", allow_module_level=True)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "grasp"


@pytest.fixture
def example(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    import pick_robot
    import run_trials

    return pick_robot, run_trials


def test_pinocchio_and_mujoco_agree_on_tcp(example) -> None:
    pick_robot, _ = example
    robot = pick_robot.panda()
    mj = pick_robot.mujoco_robot_spec(robot).compile()
    data = mujoco.MjData(mj)
    model, _ = pick_robot.pinocchio_models(robot)
    pdata = model.createData()
    fid = model.getFrameId(robot.tcp_frame)
    bid = mj.body(robot.tcp_frame).id
    assert mj.nq == model.nq == 9
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        pin.framesForwardKinematics(model, pdata, q)
        T = pdata.oMf[fid]
        np.testing.assert_allclose(data.xpos[bid], T.translation, atol=1e-6)
        np.testing.assert_allclose(data.xmat[bid].reshape(3, 3), T.rotation, atol=1e-6)


def test_seeded_gt_pick_succeeds(example) -> None:
    pick_robot, run_trials = example
    from pick_planner import GraspPlanner

    from priorpose.grasp import Gripper

    planner = GraspPlanner(pick_robot.panda())
    r = run_trials.run_trial(2, planner, Gripper.panda())
    assert r["success"], r
    assert r["lift_m"] >= 0.05 and r["category"] == "can"
