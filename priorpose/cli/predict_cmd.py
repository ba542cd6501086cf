"""``priorpose predict``: estimate poses on image files, write JSON and an overlay PNG; or on
every frame of a folder of images or a RealSense recording (``--frames``), writing JSON lines
(docs/streams.md); or on every frame of a ROS bag (``--bag``), writing the JSON lines and a
bag of vision_msgs poses, TF and markers (with ``--grasp``, a PoseArray of grasp candidates
too; docs/ros.md).

The output folder gets ``poses.json`` (the poses with the intrinsics, each object's mask id
and the model that made them), ``overlay.png`` and ``view.npz`` (points for
``priorpose view OUT --out view.html``). ``poses.json``::

    {"estimator": {"priorpose_version", "model": {"name", "sha256", "step", "file"},
                   "backend", "refine", "segmenter", "classifier", "config"},
     "inputs": {"color", "depth", "masks", "categories", "depth_scale"},
     "intrinsics": {"fx", "fy", "cx", "cy", "width", "height"},
     "image_id": "predict",
     "objects": [{"mask_id": 1, "category", "status", "message", "score", "rotation",
                  "translation_m", "size_m", "extras"}, ...]}

``mask_id`` is the object's value in the ``--masks`` label PNG (255 for a binary mask), or
null for an object of the configured segmenter (no ``--masks``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="estimate poses on an RGB-D frame from files, or on "
                                          "every frame of a folder or RealSense recording")
    p.add_argument("--color", default=None, help="colour image (PNG/JPEG)")
    p.add_argument("--depth", default=None,
                   help="depth PNG (uint16, --depth-scale units per m)")
    p.add_argument("--frames", default=None, metavar="DIR|FILE.bag",
                   help="instead of --color/--depth: every frame of a folder (color/ + depth/, "
                        "or NAME_color.png + NAME_depth.png) or a RealSense .bag/.db3 "
                        "recording; writes OUT/frames.jsonl, one JSON line per frame "
                        "(docs/streams.md); the exit code is 1 when a frame failed")
    p.add_argument("--bag", default=None, metavar="REC",
                   help="instead of --color/--depth: every frame of a ROS bag (rosbag2 folder "
                        "with .mcap or .db3, or ROS 1 .bag; colour + aligned depth + camera "
                        "info, paired by stamp); writes OUT/frames.jsonl and the bag "
                        "--bag-out of Detection3DArray, TF and markers (docs/ros.md)")
    p.add_argument("--color-topic", default=None,
                   help="with --bag: colour image topic (default "
                        "/camera/camera/color/image_raw, realsense-ros)")
    p.add_argument("--depth-topic", default=None,
                   help="with --bag: depth image topic, aligned to colour, 16UC1 mm or 32FC1 m "
                        "(default /camera/camera/aligned_depth_to_color/image_raw)")
    p.add_argument("--info-topic", default=None,
                   help="with --bag: colour camera info topic (default "
                        "/camera/camera/color/camera_info)")
    p.add_argument("--bag-out", default=None,
                   help="with --bag: the output bag folder to create (default OUT/bag)")
    p.add_argument("--bag-storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="with --bag: storage of the output bag (default mcap)")
    p.add_argument("--grasp", action="store_true",
                   help="with --bag: also plan grasps for each ok object (priorpose.grasp, "
                        "Franka Hand) and write them per frame to /priorpose/grasps "
                        "(geometry_msgs/msg/PoseArray: TCP poses in the colour optical frame, "
                        "by object, best first; docs/ros.md)")
    p.add_argument("--intrinsics", default=None,
                   help="JSON with fx, fy, cx, cy, width, height (or Open3D's "
                        "PinholeCameraIntrinsic JSON); or 'camera25' / 'real275'. With "
                        "--frames DIR: default DIR/intrinsics.json; a recording has its own")
    p.add_argument("--fps", type=float, default=30.0,
                   help="with --frames DIR: frame rate of the timestamps when the file names "
                        "are not times in seconds (default 30)")
    p.add_argument("--limit", type=int, default=None,
                   help="with --frames: estimate only the first N frames")
    p.add_argument("--track", action="store_true",
                   help="with --frames: track the objects from frame to frame (PoseTracker, "
                        "docs/tracking.md) instead of estimating each frame on its own; each "
                        "object gets a track_id")
    p.add_argument("--detect-every", type=int, default=None, metavar="N",
                   help="with --track: run the segmenter every N frames (default 5; between, "
                        "tracked objects follow their own masks)")
    p.add_argument("--masks", default=None,
                   help="label PNG: each value other than 0 and 255 is one instance (ascending "
                        "ids); a binary 0/255 mask is one instance; omit to run the configured "
                        "segmenter")
    p.add_argument("--categories", default=None,
                   help="comma-separated category per instance, in ascending id order")
    p.add_argument("--config", default=None, help="config file or preset (default: 'default')")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--device", default=None)
    p.add_argument("--depth-scale", type=float, default=None,
                   help="depth file units per metre (default: 1000 for integer PNGs in mm, 1 "
                        "for float TIFFs in m)")
    p.add_argument("--out", default="outputs/predict", help="output folder")
    p.set_defaults(func=run)


#: The ``image_id`` of the frame in ``poses.json`` and ``view.npz``.
IMAGE_ID = "predict"


def run(args: argparse.Namespace) -> int:
    from priorpose.errors import InvalidInputError

    bag = getattr(args, "bag", None)
    if bag is None and any(getattr(args, k, None) for k in (
            "color_topic", "depth_topic", "info_topic", "bag_out", "grasp")):
        raise InvalidInputError("--color-topic, --depth-topic, --info-topic, --bag-out and "
                                "--grasp are options of --bag REC")
    if (args.track or args.detect_every is not None) and args.frames is None and bag is None:
        raise InvalidInputError("--track and --detect-every follow the objects of a sequence: "
                                "pass --frames DIR|FILE.bag or --bag REC")
    if args.detect_every is not None and not args.track:
        raise InvalidInputError("--detect-every is a tracking option: add --track")
    if bag is not None:
        if args.frames or args.color or args.depth or args.masks or args.categories \
                or args.intrinsics or args.depth_scale is not None:
            raise InvalidInputError("--bag estimates every frame of a ROS bag with the "
                                    "configured segmenter, the bag's camera info and its depth "
                                    "encoding (16UC1 mm, 32FC1 m): do not also pass --frames, "
                                    "--color, --depth, --masks, --categories, --intrinsics or "
                                    "--depth-scale")
        return _run_bag(args)
    if args.frames is not None:
        if args.color or args.depth or args.masks or args.categories:
            raise InvalidInputError("--frames estimates every frame of a folder or recording "
                                    "with the configured segmenter: do not also pass --color, "
                                    "--depth, --masks or --categories")
        return _run_frames(args)
    if not (args.color and args.depth and args.intrinsics):
        raise InvalidInputError("predict needs --color, --depth and --intrinsics (one frame), "
                                "or --frames DIR|FILE.bag (a sequence)")
    return _run_one(args)


def _run_bag(args: argparse.Namespace) -> int:
    """``--bag``: the bag as a frame source through ``--frames``'s loop; each ok frame's
    Detection3DArray, TF and markers (``PoseNode.on_record``), with ``--grasp`` the PoseArray
    of the Franka Hand's grasp candidates, into the output bag."""
    from priorpose.grasp import Gripper
    from priorpose.ros.bag import PoseBagWriter
    from priorpose.ros.node import PoseNode
    from priorpose.ros.source import RosBagSource

    grasp = bool(getattr(args, "grasp", False))
    source = RosBagSource(args.bag, args.color_topic, args.depth_topic, args.info_topic)
    bag_out = Path(args.bag_out) if args.bag_out else Path(args.out) / "bag"
    writer = PoseBagWriter(bag_out, args.bag_storage, grasps=grasp)  # refuses an existing one
    node: PoseNode | None = None

    def write(rec: dict, est, tracker) -> None:
        nonlocal node
        if node is None:
            node = PoseNode(est, tracker, gripper=Gripper.panda() if grasp else None)
        if rec["ok"]:
            h = source.header(rec["frame"])
            writer.write(node.on_record(rec, (h.sec, h.nanosec), h.frame_id), h.ns)

    with writer:
        rc = _run_frames(args, source, write)
    topics = ", ".join(topic for topic, _ in writer.topics.values())
    print(f"wrote {bag_out}: {writer.count} frames of {topics}")
    return rc


def _run_frames(args: argparse.Namespace, source=None, on_record=None) -> int:
    """``--frames`` (and ``--bag``): every frame of ``source`` (None: ``open_frames`` of
    ``--frames``) to ``OUT/frames.jsonl``; ``on_record(rec, estimator, tracker)`` is called
    with each record after it is written (``--bag`` writes its messages there)."""
    import sys

    from priorpose import PoseEstimator, PoseTracker
    from priorpose.estimator.stream import predict_frames
    from priorpose.sources import open_frames

    if source is None:
        source = open_frames(args.frames, args.intrinsics, depth_scale=args.depth_scale,
                             fps=args.fps)
    overrides = {k: v for k, v in (("checkpoint", args.checkpoint), ("device", args.device)) if v}
    est = PoseEstimator.from_config(args.config, **overrides)
    tracker = None
    if args.track:
        tracker = PoseTracker(est, **({} if args.detect_every is None
                                      else {"detect_every": args.detect_every}))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "frames.jsonl"
    n = failed = 0
    with open(path, "w") as f:
        for rec in predict_frames(est, source, limit=args.limit, tracker=tracker):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            if on_record is not None:
                on_record(rec, est, tracker)
            n += 1
            if rec["ok"]:
                ok = sum(o["status"] == "ok" for o in rec["objects"])
                ids = ("  tracks " + ",".join(str(o["track_id"]) for o in rec["objects"]
                                              if o["track_id"] is not None)) if tracker else ""
                print(f"[{rec['frame']}] t={rec['timestamp_s']:.3f} s  {len(rec['objects'])} "
                      f"objects, {ok} ok{ids}  {rec['timings_ms']['total']:.0f} ms")
            else:
                failed += 1
                print(f"[{rec['frame']}] failed: {rec['error']['type']}: "
                      f"{rec['error']['message']}", file=sys.stderr)
    print(f"wrote {path}: {n} frames, {failed} failed")
    return 1 if failed else 0


def _run_one(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np
    from PIL import Image

    from priorpose import CameraIntrinsics, Detection, PoseEstimator, RGBDFrame
    from priorpose.core.images import read_image
    from priorpose.errors import InvalidInputError
    from priorpose.viz import draw_poses
    from priorpose.viz.view_data import object_views, write_view_data

    K = CameraIntrinsics.from_spec(args.intrinsics)
    frame = RGBDFrame.from_files(args.color, args.depth, K, depth_scale=args.depth_scale)
    detections = None
    mask_ids: list[int | None] = []
    if args.masks:
        labels = read_image(args.masks, "label PNG (one value per instance, 0/255 background)")
        if labels.ndim == 3:
            labels = labels[..., 0]
        values = {int(v) for v in np.unique(labels)}
        if values <= {0, 255} and 255 in values and 0 in values:
            ids = [255]  # a binary 0/255 mask: one instance (the white pixels)
        else:
            ids = sorted(values - {0, 255})
        if not ids:
            raise InvalidInputError(
                f"{args.masks} holds no instance: its only values are {sorted(values)} (0 and "
                "255 are background). Write one value per instance (1, 2, ...), or a binary "
                "0/255 mask for one object")
        cats = args.categories.split(",") if args.categories else [None] * len(ids)
        if len(cats) != len(ids):
            raise InvalidInputError(
                f"{len(ids)} instances in {args.masks} (ids {ids}) but {len(cats)} categories given"
            )
        detections = [Detection(labels == i, c) for i, c in zip(ids, cats)]
        mask_ids = list(ids)
    overrides = {k: v for k, v in (("checkpoint", args.checkpoint), ("device", args.device)) if v}
    est = PoseEstimator.from_config(args.config, **overrides)
    if detections is None:
        detections = est.segmenter.segment(frame) if est.segmenter is not None else None
        mask_ids = [None] * len(detections or [])
    poses = est.predict(frame, detections)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "estimator": est.describe(),
        "inputs": {"color": str(args.color), "depth": str(args.depth), "masks": args.masks,
                   "categories": args.categories, "depth_scale": args.depth_scale},
        "intrinsics": dataclasses.asdict(K),
        "image_id": IMAGE_ID,
        "objects": [{"mask_id": m, **p.to_dict()} for m, p in zip(mask_ids, poses)],
    }
    (out / "poses.json").write_text(json.dumps(doc, indent=2))
    Image.fromarray(draw_poses(frame.color, K, poses)).save(out / "overlay.png")
    views = object_views(IMAGE_ID, frame, [d.mask for d in detections or []], poses, est.priors,
                         list(range(len(poses))))
    write_view_data(out / "view.npz", views)
    for i, p in enumerate(poses):
        desc = (f"t=({p.translation[0]:+.3f},{p.translation[1]:+.3f},{p.translation[2]:+.3f}) m "
                f"size=({p.size[0]:.3f},{p.size[1]:.3f},{p.size[2]:.3f}) m") if p.ok else p.message
        print(f"[{i}] {p.category:<8} {p.status.value:<15} {desc}")
    print(f"wrote {out / 'poses.json'}, {out / 'overlay.png'} and {out / 'view.npz'} "
          f"(priorpose view {out} --out view.html)")
    return 0
