"""Seeded pick trials: Panda + table-top objects, poses -> grasp candidates -> IK -> physics.

    python examples/grasp/run_trials.py --trials 20 --seed 0 --poses gt
    python examples/grasp/run_trials.py --trials 20 --poses estimated --backend geometric
    python examples/grasp/run_trials.py --trials 1 --record /tmp/pick   # PNG frames

``--poses gt`` uses the simulator's ground-truth poses (no estimator needed);
``--poses estimated`` renders the RGB-D frame (Open3D raycasting of the same meshes),
passes ground-truth instance masks as detections to
``priorpose.estimator.PoseEstimator.from_config({"backend": {"name": NAME}})`` and grasps
with its estimates. The planner only ever sees the poses it is given.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

if "--record" in sys.argv:  # MuJoCo picks its GL backend at import time; headless needs EGL
    os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from pick_planner import GraspPlanner  # noqa: E402
from pick_robot import mujoco_robot_spec, panda  # noqa: E402
from pick_scene import build_mujoco_model, gt_poses_cam, render_rgbd, sample_scene  # noqa: E402
from pick_sim import execute_pick  # noqa: E402

from priorpose.core import ObjectPose  # noqa: E402
from priorpose.grasp import Gripper, grasp_candidates, to_world  # noqa: E402

REASONS = ("no_pose", "no_candidate", "ik_failed", "collision", "slipped")


def _pose_to_world(p: ObjectPose, T_world_from_cam: np.ndarray) -> ObjectPose:
    if not p.ok:
        return p
    T = T_world_from_cam @ p.T_cam_from_obj
    return p.replace(rotation=T[:3, :3], translation=T[:3, 3])


def _estimated_poses(scene, estimator) -> list[ObjectPose]:
    frame, dets = render_rgbd(scene)
    seen = [d for d in dets if d is not None]
    est = iter(estimator.predict(frame, seen))
    return [next(est) if d is not None else ObjectPose.failure(o.category, "empty_mask", "unseen")
            for d, o in zip(dets, scene.objects)]


def run_trial(seed: int, planner: GraspPlanner, gripper: Gripper, estimator=None,
              categories=("can", "bottle", "mug"), record: Path | None = None) -> dict:
    """One seeded trial; returns {'success', 'reason', 'category', 'label', 'lift_m', ...}."""
    robot = planner.robot
    scene = sample_scene(seed, categories=categories)
    target = scene.objects[scene.target]
    out = {"seed": seed, "category": target.category, "success": False, "reason": "",
           "label": "", "lift_m": 0.0}
    poses_cam = gt_poses_cam(scene) if estimator is None else _estimated_poses(scene, estimator)
    pose = poses_cam[scene.target]
    if not pose.ok:
        out["reason"] = "no_pose"
        return out
    T_wc = scene.T_world_from_cam
    up_cam = np.linalg.inv(T_wc)[:3, :3] @ scene.table_normal_world
    cands = to_world(grasp_candidates(pose, gripper, table_normal_cam=up_cam), T_wc)
    planner.set_world([_pose_to_world(p, T_wc) for p in poses_cam], scene.target)
    plan = planner.plan(cands, robot.q_home.copy())
    if not plan.ok:
        out["reason"] = plan.reason
        return out
    model = build_mujoco_model(scene, mujoco_robot_spec(robot))
    res = execute_pick(model, scene, robot, plan, robot.q_home, record_dir=record)
    out.update(success=res.success, reason=res.reason, label=plan.candidate.label,
               lift_m=res.lift_m)
    return out


def _make_estimator(backend: str):
    try:
        from priorpose.estimator import PoseEstimator
    except ImportError as e:
        raise SystemExit(f"--poses estimated needs priorpose.estimator ({e})") from e
    return PoseEstimator.from_config({"backend": {"name": backend}})


def _make_estimator_from_config(config: str):
    from priorpose.estimator import PoseEstimator

    return PoseEstimator.from_config(config)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="first scene seed (trial i: seed + i)")
    ap.add_argument("--poses", choices=("gt", "estimated"), default="gt")
    ap.add_argument("--backend", action="append",
                    help="estimator backend(s) for --poses estimated (repeatable)")
    ap.add_argument("--config", action="append",
                    help="estimator config file or preset for --poses estimated (repeatable), "
                         "e.g. geometric-icp or priorpose")
    ap.add_argument("--categories", default="can,bottle,mug",
                    help="comma-separated target/distractor categories")
    ap.add_argument("--record", type=Path, default=None,
                    help="write PNG frames of the first trial to DIR (MuJoCo offscreen GL)")
    args = ap.parse_args(argv)
    categories = tuple(c.strip() for c in args.categories.split(",") if c.strip())
    robot = panda()
    planner = GraspPlanner(robot)
    gripper = Gripper.panda()
    if args.poses == "gt":
        runs = [("gt", None)]
    else:
        runs = [(b, _make_estimator(b)) for b in (args.backend or [])]
        runs += [(c, _make_estimator_from_config(c)) for c in (args.config or [])]
        runs = runs or [("geometric", _make_estimator("geometric"))]
    rows = []
    for name, est in runs:
        t0 = time.time()
        results = []
        for i in range(args.trials):
            rec = args.record if (args.record is not None and i == 0) else None
            r = run_trial(args.seed + i, planner, gripper, est, categories, rec)
            results.append(r)
            print(f"[{name}] seed {r['seed']:4d} {r['category']:7s} "
                  f"{'ok  ' if r['success'] else 'FAIL'} {r['label'] or '-':7s} "
                  f"{r['reason'] or '':12s} lift {r['lift_m']:+.3f} m", flush=True)
        rows.append((name, results, time.time() - t0))
    print()
    print(f"{'poses':12s} {'trials':>6s} {'success':>8s} " + " ".join(f"{r:>12s}" for r in REASONS)
          + f" {'wall s':>7s}")
    for name, results, wall in rows:
        n_ok = sum(r["success"] for r in results)
        cnt = Counter(r["reason"] for r in results if not r["success"])
        print(f"{name:12s} {len(results):6d} {100 * n_ok / max(len(results), 1):7.1f}% "
              + " ".join(f"{cnt.get(r, 0):12d}" for r in REASONS) + f" {wall:7.1f}")
    per_cat = Counter((r["category"], r["success"]) for _, res, _ in rows for r in res)
    cats = sorted({c for c, _ in per_cat})
    print("per category: " + ", ".join(
        f"{c} {per_cat[(c, True)]}/{per_cat[(c, True)] + per_cat[(c, False)]}" for c in cats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
