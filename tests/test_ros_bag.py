"""ROS bags in, vision_msgs out: ``priorpose predict --bag`` and :class:`PoseNode`, with no
ROS installed (rosbags writes the input bags and reads the output back)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from priorpose import CameraIntrinsics
from priorpose.cli import main

pytest.importorskip("rosbags", reason="the ROS extra is not installed: pip install 'priorpose[ros]'")

from priorpose.ros.messages import ros_typestore  # noqa: E402
from priorpose.ros.source import REALSENSE_TOPICS  # noqa: E402

# a 320x240 CAMERA25-like camera: the tabletop segmenter still finds the objects, 4x cheaper
CAM = CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240)
T0 = 1_700_000_000 * 10**9 + 123_456_789  # ns: a wall-clock stamp, with nanoseconds
PERIOD = 33_333_333  # ns (30 fps)
OPTICAL = "camera_color_optical_frame"


@pytest.fixture(scope="module")
def scenes():
    from priorpose.synth import render_scene, sample_scene

    return [render_scene(sample_scene(s, CAM, split="test", n_objects=2, n_distractors=0),
                         nthreads=1) for s in (3, 4)]


def _mm(rendered) -> np.ndarray:
    return np.round(rendered.frame.depth * 1000).astype(np.uint16)


def _frames(scenes):
    """(colour, depth array, encoding, colour stamp, depth stamp) of the test bag: scene 0
    twice (16UC1), scene 1 in 32FC1, then scene 1 again with its depth 25 ms late (more than
    half a frame: not paired)."""
    a, b = scenes
    f32 = (_mm(b).astype(np.float32) / np.float32(1000))
    return [(a.frame.color, _mm(a), "16UC1", T0, T0 + 1_000_000),
            (a.frame.color, _mm(a), "16UC1", T0 + PERIOD, T0 + PERIOD),
            (b.frame.color, f32, "32FC1", T0 + 2 * PERIOD, T0 + 2 * PERIOD - 2_000_000),
            (b.frame.color, _mm(b), "16UC1", T0 + 3 * PERIOD, T0 + 3 * PERIOD + 25_000_000)]


def _header(ts, t_ns: int, frame_id: str = OPTICAL):
    T = ts.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame_id)


def _image(ts, t_ns: int, pixels: np.ndarray, encoding: str):
    h, w = pixels.shape[:2]
    data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, t_ns), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=data.size // h, data=data)


def _info(ts, t_ns: int, K: CameraIntrinsics = CAM):
    T = ts.types
    k = np.array([K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1], np.float64)
    return T["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, t_ns), height=K.height, width=K.width, distortion_model="plumb_bob",
        d=np.zeros(5), k=k, r=np.eye(3).reshape(-1),
        p=np.array([K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0], np.float64),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))


def write_bag(path: Path, frames, storage: str = "mcap", topics: dict | None = None,
              info: bool = True, color_encoding: str = "rgb8") -> Path:
    """A rosbag2 bag of ``frames`` on realsense-ros's topics (messages in stamp order)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = ros_typestore()
    topics = {**REALSENSE_TOPICS, **(topics or {})}
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgs = []
    for color, depth, enc, tc, td in frames:
        msgs.append((tc, "color", _image(ts, tc, color, color_encoding)))
        if info:
            msgs.append((tc, "info", _info(ts, tc)))
        msgs.append((td, "depth", _image(ts, td, depth, enc)))
    with Writer(path, version=9, storage_plugin=plugin) as w:
        types = {"color": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image",
                 "info": "sensor_msgs/msg/CameraInfo"}
        conns = {r: w.add_connection(topics[r], types[r], typestore=ts) for r in types}
        for t, role, msg in sorted(msgs, key=lambda m: m[0]):
            w.write(conns[role], t, ts.serialize_cdr(msg, types[role]))
    return path


def write_folder(path: Path, frames) -> Path:
    """The same frames as a folder (color/ + depth/): PNG mm for 16UC1, float TIFF m for
    32FC1, so that ``predict --frames`` reads the very same numbers."""
    from PIL import Image

    (path / "color").mkdir(parents=True)
    (path / "depth").mkdir()
    for i, (color, depth, enc, _, _) in enumerate(frames):
        Image.fromarray(color).save(path / "color" / f"{i:04d}.png")
        Image.fromarray(depth).save(path / "depth" / f"{i:04d}{'.png' if enc == '16UC1' else '.tiff'}")
    CAM.save(path / "intrinsics.json")
    return path


def read_bag(path: Path) -> dict[str, list]:
    """topic -> [(log time ns, message)] of a bag, read with rosbags' AnyReader (no type store:
    the definitions are in the bag)."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _quat_matrix(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


def _vec(v) -> list[float]:
    return [v.x, v.y, v.z]


def _check_frame_messages(det_msg, tf_msg, marker_msg, rec: dict, stamp_ns: int,
                          tracked: bool) -> None:
    """One output frame against ``predict --frames``'s record of the same frame."""
    sec, nsec = divmod(stamp_ns, 10**9)
    ok = [(k, o) for k, o in enumerate(rec["objects"]) if o["status"] == "ok"]
    assert ok, "the frame has objects"
    assert (det_msg.header.stamp.sec, det_msg.header.stamp.nanosec) == (sec, nsec)
    assert det_msg.header.frame_id == OPTICAL
    assert len(det_msg.detections) == len(ok) and len(tf_msg.transforms) == len(ok)
    for d, tf, (k, o) in zip(det_msg.detections, tf_msg.transforms, ok):
        ident = str(o["track_id"]) if tracked else str(k)
        assert d.id == ident and d.header.frame_id == OPTICAL
        c = d.bbox.center
        # to float32: the poses are the very numbers predict wrote
        np.testing.assert_allclose(_vec(c.position), o["translation_m"], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(_vec(d.bbox.size), o["size_m"], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(_quat_matrix(c.orientation), o["rotation"], atol=2e-6)
        (hyp,) = d.results
        assert hyp.hypothesis.class_id == o["category"]
        assert hyp.hypothesis.score == pytest.approx(o["score"])
        assert _vec(hyp.pose.pose.position) == _vec(c.position)
        assert tf.header.frame_id == OPTICAL and tf.child_frame_id == f"{o['category']}_{ident}"
        assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == (sec, nsec)
        assert _vec(tf.transform.translation) == _vec(c.position)
        assert [tf.transform.rotation.w, tf.transform.rotation.x] == [c.orientation.w,
                                                                       c.orientation.x]
    _check_markers(marker_msg, ok)


def _rotate_x(q) -> np.ndarray:
    """[1, 0, 0] rotated by the quaternion ``q``: where an ARROW marker with this orientation
    points."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q.x, q.y, q.z, q.w]).apply([1.0, 0.0, 0.0])


def _check_markers(marker_msg, ok: list[tuple[int, dict]]) -> None:
    """A frame's MarkerArray: DELETEALL, then per ok object k (its index in the record) a CUBE,
    a label and the three axis ARROWs, ids 5k..5k+4."""
    m = marker_msg.markers
    assert m[0].action == 3  # DELETEALL: last frame's boxes go
    # CUBE, TEXT_VIEW_FACING, ARROW x, y, z per object
    assert [x.type for x in m[1:]] == [1, 9, 0, 0, 0] * len(ok)
    assert all(x.header.frame_id == OPTICAL and x.ns == "priorpose" for x in m)
    ids = [x.id for x in m[1:]]
    assert len(set(ids)) == len(ids)  # unique in the frame
    assert ids == [5 * k + j for k, _ in ok for j in range(5)]  # by the object's index
    for n, (_, o) in enumerate(ok):
        cube, text, *arrows = m[1 + 5 * n: 6 + 5 * n]
        assert _vec(cube.scale) == pytest.approx(o["size_m"])
        assert o["category"] in text.text
        R, t = np.asarray(o["rotation"]), o["translation_m"]
        length = 0.5 * max(o["size_m"])
        for i, (a, rgb) in enumerate(zip(arrows, ((1, 0, 0), (0, 1, 0), (0, 0, 1)))):
            assert a.action == 0 and len(a.points) == 0  # a pose arrow, along its +x
            np.testing.assert_allclose(_rotate_x(a.pose.orientation), R[:, i], atol=1e-5)
            np.testing.assert_allclose(_vec(a.pose.position), t, rtol=1e-6, atol=1e-7)
            assert [a.color.r, a.color.g, a.color.b, a.color.a] == [*rgb, 1.0]
            assert a.scale.x == pytest.approx(length)
            assert a.scale.y == a.scale.z and 0.002 <= a.scale.y <= 0.01


def _run_bag_and_folder(tmp: Path, scenes, storage: str, track: bool):
    frames = _frames(scenes)
    bag = write_bag(tmp / f"rec_{storage}", frames, storage)
    folder = write_folder(tmp / "folder", frames[:3])  # the three frames the bag pairs
    extra = ["--track", "--detect-every", "1"] if track else []  # frame 2 is another scene
    rc = main(["predict", "--bag", str(bag), "--config", "priorpose", "--out",
               str(tmp / "out_bag"), "--bag-storage", storage, *extra])
    rc_frames = main(["predict", "--frames", str(folder), "--config", "priorpose", "--out",
                      str(tmp / "out_frames"), *extra])
    assert rc_frames == 0
    return rc, read_bag(tmp / "out_bag" / "bag"), _lines(
        tmp / "out_bag" / "frames.jsonl"), _lines(tmp / "out_frames" / "frames.jsonl")


@pytest.fixture(scope="module")
def mcap_run(scenes, tmp_path_factory):
    """``predict --bag`` on an .mcap bag and ``predict --frames`` on the same frames."""
    import contextlib
    import io

    tmp = tmp_path_factory.mktemp("mcap")
    err = io.StringIO()  # capsys is function-scoped
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        rc, got, bag_recs, folder_recs = _run_bag_and_folder(tmp, scenes, "mcap", False)
    return {"rc": rc, "out": out.getvalue(), "err": err.getvalue(), "bag": got,
            "bag_recs": bag_recs, "folder_recs": folder_recs, "tmp": tmp}


def _check_run(rc, err, got, bag_recs, folder_recs, tracked):
    assert rc == 1  # the stamp-gap frame failed
    assert [r["frame"] for r in bag_recs] == [0, 1, 2, 3]
    assert [r["ok"] for r in bag_recs] == [True, True, True, False]
    gap = bag_recs[3]["error"]
    assert gap["type"] == "FrameSourceError" and "25.0 ms away" in gap["message"]
    assert "not paired" in gap["message"] and "[3] failed" in err
    assert bag_recs[0]["timestamp_source"] == "device"
    assert bag_recs[1]["timestamp_s"] == pytest.approx((T0 + PERIOD) / 1e9)
    assert bag_recs[0]["files"][0].endswith(f"{REALSENSE_TOPICS['color']}#0")
    assert bag_recs[0]["intrinsics"] == {"fx": 288.75, "fy": 288.75, "cx": 159.5, "cy": 119.5,
                                         "width": 320, "height": 240}
    topics = {"/priorpose/detections", "/tf", "/priorpose/markers"}
    assert set(got) == topics
    stamps = [T0, T0 + PERIOD, T0 + 2 * PERIOD]
    for t in topics:
        assert [ts for ts, _ in got[t]] == stamps  # written at the colour stamps
    for i in range(3):
        _check_frame_messages(got["/priorpose/detections"][i][1], got["/tf"][i][1],
                              got["/priorpose/markers"][i][1], folder_recs[i], stamps[i],
                              tracked)
        # the bag's own records hold the same poses as the folder's
        for a, b in zip(bag_recs[i]["objects"], folder_recs[i]["objects"]):
            assert a["translation_m"] == b["translation_m"] and a["size_m"] == b["size_m"]


def test_predict_bag_mcap_writes_the_poses_of_predict_frames(mcap_run):
    r = mcap_run
    _check_run(r["rc"], r["err"], r["bag"], r["bag_recs"], r["folder_recs"], tracked=False)
    assert "wrote" in r["out"] and "3 frames of /priorpose/detections" in r["out"]


def test_predict_bag_db3_with_track_gives_track_ids(scenes, tmp_path, capsys):
    rc, got, bag_recs, folder_recs = _run_bag_and_folder(tmp_path, scenes, "sqlite3", True)
    captured = capsys.readouterr()
    assert (tmp_path / "out_bag" / "bag" / "bag.db3").is_file()
    _check_run(rc, captured.err, got, bag_recs, folder_recs, tracked=True)
    ids = [[d.id for d in m.detections] for _, m in got["/priorpose/detections"]]
    assert ids[0] == ids[1]  # the same scene twice: the same tracks
    assert all(o["track_id"] is not None for r in bag_recs[:3] for o in r["objects"]
               if o["status"] == "ok")


def test_pose_node_on_frame_gives_the_messages_of_the_bag(mcap_run, scenes):
    """The transport seam: PoseNode.on_frame on the bag's messages = what the bag got."""
    from priorpose import PoseEstimator
    from priorpose.errors import FrameSourceError, InvalidInputError
    from priorpose.ros import PoseNode

    ts = ros_typestore()
    node = PoseNode(PoseEstimator.from_config("priorpose"))
    got = mcap_run["bag"]
    for i, (color, depth, enc, tc, td) in enumerate(_frames(scenes)[:3]):
        det, tf, markers, grasps = node.on_frame(_image(ts, tc, color, "rgb8"),
                                                 _image(ts, td, depth, enc), _info(ts, tc))
        assert grasps is None  # no gripper, no planning
        for mine, (t, theirs) in ((det, got["/priorpose/detections"][i]),
                                  (tf, got["/tf"][i]), (markers, got["/priorpose/markers"][i])):
            assert t == tc
            # the same bytes once serialised (the bag's messages come from another type store)
            name = mine.__msgtype__
            assert ts.serialize_cdr(mine, name) == _reserialize(theirs, name)
        assert node.last_record["ok"] and node.stats["last_ms"] > 0
    assert node.stats == {"frames": 3, "failed": 0, "last_ms": node.stats["last_ms"]}
    color, depth, _, tc, _ = _frames(scenes)[0]
    with pytest.raises(InvalidInputError, match="'mono16' is not supported"):
        node.on_frame(_image(ts, tc, color, "rgb8"), _image(ts, tc, depth, "mono16"),
                      _info(ts, tc))
    with pytest.raises(FrameSourceError, match="must be aligned to the colour camera"):
        node.on_frame(_image(ts, tc, color, "rgb8"), _image(ts, tc, depth[::2, ::2], "16UC1"),
                      _info(ts, tc))
    with pytest.raises(InvalidInputError, match="no calibration"):
        info = _info(ts, tc)
        info.k[:] = 0
        node.on_frame(_image(ts, tc, color, "rgb8"), _image(ts, tc, depth, "16UC1"), info)
    assert node.stats["frames"] == 6 and node.stats["failed"] == 3


def _ok_poses(rec: dict):
    """The ObjectPose of each ok object of a frames.jsonl record."""
    from priorpose.core import ObjectPose

    return [ObjectPose(o["category"], o["rotation"], o["translation_m"], o["size_m"],
                       score=o["score"]) for o in rec["objects"] if o["status"] == "ok"]


def _check_grasps(msg, poses, gripper) -> int:
    """A PoseArray against the planner's candidates of ``poses``: by object, best first, each
    the TCP frame in the camera frame of the poses (the colour optical frame). Returns the
    count."""
    from priorpose.grasp import grasp_candidates

    expected = [c for p in poses for c in grasp_candidates(p, gripper)]
    assert len(msg.poses) == len(expected)
    for got, c in zip(msg.poses, expected):
        T = c.T_cam_from_grasp  # camera frame = the frame of the object poses
        np.testing.assert_allclose(_vec(got.position), T[:3, 3], atol=1e-5)
        np.testing.assert_allclose(_quat_matrix(got.orientation), T[:3, :3], atol=1e-5)
    return len(expected)


def test_pose_messages_axes_ids_and_grasps_of_given_poses():
    """pose_messages on poses given by hand: a failed object in between keeps the others' ids
    (5k..5k+4, k the index); the arrows turn +x onto the rotation's columns; with a gripper
    the PoseArray is the planner's."""
    from scipy.spatial.transform import Rotation

    from priorpose.grasp import Gripper
    from priorpose.ros.convert import pose_messages

    ts = ros_typestore()
    R1 = Rotation.from_euler("xyz", [20.0, -35.0, 110.0], degrees=True).as_matrix()
    R2 = Rotation.from_euler("zyx", [-150.0, 80.0, 5.0], degrees=True).as_matrix()
    objs = [{"category": "mug", "status": "ok", "score": 0.9, "rotation": R1.tolist(),
             "translation_m": [0.05, -0.02, 0.6], "size_m": [0.11, 0.08, 0.06]},
            {"category": "bowl", "status": "too_few_points", "score": 0.0,
             "rotation": np.eye(3).tolist(), "translation_m": [0.0, 0.0, 0.0],
             "size_m": [0.0, 0.0, 0.0]},
            {"category": "bottle", "status": "ok", "score": 0.7, "rotation": R2.tolist(),
             "translation_m": [-0.1, 0.03, 0.8], "size_m": [0.06, 0.2, 0.06]}]
    ok = [(0, objs[0]), (2, objs[2])]
    msgs = pose_messages(ts, (12, 34), OPTICAL, objs)
    assert msgs.grasps is None
    _check_markers(msgs.markers, ok)
    assert [x.id for x in msgs.markers.markers[6:]] == [10, 11, 12, 13, 14]
    gripper = Gripper.panda()
    with_grasps = pose_messages(ts, (12, 34), OPTICAL, objs, gripper)
    g = with_grasps.grasps
    assert g.__msgtype__ == "geometry_msgs/msg/PoseArray"
    assert (g.header.stamp.sec, g.header.stamp.nanosec, g.header.frame_id) == (12, 34, OPTICAL)
    poses = _ok_poses({"objects": objs})
    assert _check_grasps(g, poses, gripper) > 0
    # the planner's ranking within an object, the objects in order: the mug's come first
    assert np.linalg.norm(_vec(g.poses[0].position) - np.array(objs[0]["translation_m"])) < 0.1
    assert np.linalg.norm(_vec(g.poses[-1].position) - np.array(objs[2]["translation_m"])) < 0.15
    for field in ("detections", "tf", "markers"):  # the gripper changes nothing else
        name = getattr(msgs, field).__msgtype__
        assert ts.serialize_cdr(getattr(msgs, field), name) == ts.serialize_cdr(
            getattr(with_grasps, field), name)


def test_predict_bag_grasp_writes_the_planners_candidates(mcap_run, tmp_path, capsys):
    """``predict --bag --grasp``: one PoseArray per estimated frame on /priorpose/grasps, the
    planner's candidates of the frame's poses; the other topics as without --grasp (whose bag
    has no /priorpose/grasps)."""
    from priorpose import PoseEstimator
    from priorpose.errors import InvalidInputError
    from priorpose.grasp import Gripper
    from priorpose.ros import PoseBagWriter, PoseNode

    assert "/priorpose/grasps" not in mcap_run["bag"]
    rc = main(["predict", "--bag", str(mcap_run["tmp"] / "rec_mcap"), "--config", "priorpose",
               "--out", str(tmp_path / "out"), "--grasp"])
    out = capsys.readouterr().out
    assert rc == 1  # the stamp-gap frame, as without --grasp
    assert ("3 frames of /priorpose/detections, /tf, /priorpose/markers, /priorpose/grasps"
            in out)
    got = read_bag(tmp_path / "out" / "bag")
    recs = _lines(tmp_path / "out" / "frames.jsonl")
    assert set(got) == {"/priorpose/detections", "/tf", "/priorpose/markers",
                        "/priorpose/grasps"}
    stamps = [T0, T0 + PERIOD, T0 + 2 * PERIOD]
    assert [t for t, _ in got["/priorpose/grasps"]] == stamps
    gripper = Gripper.panda()
    node = PoseNode(PoseEstimator.from_config("priorpose"), gripper=gripper)
    ts = ros_typestore()
    total = 0
    for i, stamp in enumerate(stamps):
        msg = got["/priorpose/grasps"][i][1]
        sec, nsec = divmod(stamp, 10**9)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nsec)
        assert msg.header.frame_id == OPTICAL
        total += _check_grasps(msg, _ok_poses(recs[i]), gripper)
        for topic in ("/priorpose/detections", "/tf", "/priorpose/markers"):
            name = got[topic][i][1].__msgtype__
            assert _reserialize(got[topic][i][1], name) == _reserialize(
                mcap_run["bag"][topic][i][1], name)
        # PoseNode with the gripper: the same PoseArray, byte for byte
        mine = node.on_record(recs[i], (sec, nsec), OPTICAL).grasps
        assert ts.serialize_cdr(mine, "geometry_msgs/msg/PoseArray") == _reserialize(
            msg, "geometry_msgs/msg/PoseArray")
    assert total > 0
    # a writer with the grasps topic refuses messages without grasps
    no_grasps = PoseNode(node.estimator).on_record(recs[0], (1, 0), OPTICAL)
    with PoseBagWriter(tmp_path / "refused", grasps=True) as w:
        with pytest.raises(InvalidInputError, match="no grasps"):
            w.write(no_grasps, 1)


def _reserialize(msg, name: str) -> bytes:
    """CDR bytes of a message read back from a bag (its class is the reader's, its fields the
    same), through priorpose's type store."""
    ts = ros_typestore()

    def convert(x):
        if hasattr(x, "__msgtype__"):
            cls = ts.types[x.__msgtype__]
            return cls(**{f: convert(getattr(x, f)) for f in cls.__dataclass_fields__
                          if f != "__msgtype__"})
        if isinstance(x, list):
            return [convert(v) for v in x]
        return x

    return ts.serialize_cdr(convert(msg), name)


def test_image_conversion_reads_bgr_padding_and_32fc1_nan():
    from priorpose.ros.convert import color_from_image, depth_from_image

    ts = ros_typestore()
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    padded = np.zeros((4, 16), np.uint8)  # step 16 > 15 bytes of pixels per row
    padded[:, :15] = rgb[..., ::-1].reshape(4, 15)
    msg = _image(ts, T0, rgb, "bgr8")
    msg.data, msg.step = padded.reshape(-1), 16
    np.testing.assert_array_equal(color_from_image(msg), rgb)
    d = np.full((4, 5), 0.5, np.float32)
    d[1, 2] = np.nan
    depth, scale = depth_from_image(_image(ts, T0, d, "32FC1"))
    assert scale == 1.0 and depth.dtype == np.float32 and np.isnan(depth[1, 2])
    big = _image(ts, T0, np.full((4, 5), 700, np.dtype(">u2")), "16UC1")
    big.is_bigendian = 1
    depth, scale = depth_from_image(big)
    assert scale == 1000.0 and depth.dtype == np.uint16 and (depth == 700).all()


def test_bad_bags_get_typed_errors(scenes, tmp_path, capsys):
    from priorpose.errors import FrameSourceError, InvalidInputError
    from priorpose.ros import RosBagSource

    frames = _frames(scenes)[:2]
    # realsense-ros before 4.51: no second "camera" in the names
    old = {"color": "/camera/color/image_raw",
           "depth": "/camera/aligned_depth_to_color/image_raw",
           "info": "/camera/color/camera_info"}
    bag = write_bag(tmp_path / "old", frames, topics=old)
    with pytest.raises(FrameSourceError) as e:
        RosBagSource(bag)
    msg = str(e.value)
    assert "no color topic /camera/camera/color/image_raw (pass --color-topic)" in msg
    assert "/camera/color/camera_info (sensor_msgs/msg/CameraInfo, 2 messages)" in msg
    assert "topics of type sensor_msgs/msg/Image: ['/camera/color/image_raw'" in msg
    rc = main(["predict", "--bag", str(bag), "--out", str(tmp_path / "o1")])
    assert rc == 1 and "error: " in capsys.readouterr().err  # no traceback
    # ... read with the topics named
    src = RosBagSource(bag / "old.mcap", old["color"], old["depth"], old["info"])
    items = list(src)
    assert len(src) == 2 and [it.ok for it in items] == [True, True]
    np.testing.assert_array_equal(items[0].frame.color, scenes[0].frame.color)
    np.testing.assert_allclose(items[0].frame.depth, _mm(scenes[0]) / np.float32(1000))
    assert src.header(1).ns == T0 + PERIOD and src.header(1).frame_id == OPTICAL
    # an unsupported depth encoding, at open
    mono = [(c, d, "mono16", tc, td) for c, d, _, tc, td in frames]
    with pytest.raises(FrameSourceError, match=r"encoding 'mono16'; read: \['16UC1', '32FC1'\]"):
        RosBagSource(write_bag(tmp_path / "mono", mono))
    with pytest.raises(FrameSourceError, match="encoding 'yuv422'"):
        RosBagSource(write_bag(tmp_path / "yuv", frames, "sqlite3", color_encoding="yuv422"))
    # no camera info
    with pytest.raises(FrameSourceError,
                       match="no camera info message on /camera/camera/color/camera_info"):
        RosBagSource(write_bag(tmp_path / "noinfo", frames, info=False))
    # not a bag
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrameSourceError, match="without metadata.yaml"):
        RosBagSource(tmp_path / "empty")
    with pytest.raises(FrameSourceError, match="does not exist"):
        RosBagSource(tmp_path / "nothing")
    # options that need --bag, and --bag with the options of other inputs
    from priorpose.cli import build_parser
    from priorpose.cli.predict_cmd import run

    for argv, what in ((["--frames", str(tmp_path), "--color-topic", "/x"], "options of --bag"),
                       (["--frames", str(tmp_path), "--grasp"], "options of --bag"),
                       (["--bag", str(bag), "--intrinsics", "real275"], "do not also pass")):
        with pytest.raises(InvalidInputError, match=what):
            run(build_parser().parse_args(["predict", *argv]))
    # an output bag that exists already: refused before any estimate
    (tmp_path / "taken").mkdir()
    with pytest.raises(InvalidInputError, match="exists already"):
        run(build_parser().parse_args(["predict", "--bag", str(bag), "--color-topic",
                                       old["color"], "--depth-topic", old["depth"],
                                       "--info-topic", old["info"], "--bag-out",
                                       str(tmp_path / "taken")]))


def test_ros1_bag_is_read(scenes, tmp_path):
    """ROS 1 .bag (rosbags writes and reads it): ROS 1 field names (K, D), old topic names."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from priorpose.ros import RosBagSource

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    color, depth, _, tc, td = _frames(scenes)[0]

    def header(t):
        return T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](
            sec=t // 10**9, nanosec=t % 10**9), frame_id=OPTICAL)

    def image(t, px, enc):
        data = np.ascontiguousarray(px).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](header=header(t), height=px.shape[0], width=px.shape[1],
                                          encoding=enc, is_bigendian=0,
                                          step=data.size // px.shape[0], data=data)

    k = np.array([CAM.fx, 0, CAM.cx, 0, CAM.fy, CAM.cy, 0, 0, 1], np.float64)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header(tc), height=240, width=320, distortion_model="plumb_bob", D=np.zeros(5),
        K=k, R=np.eye(3).reshape(-1), P=np.zeros(12), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))
    path = tmp_path / "rec.bag"
    topics = ("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
              "/camera/color/camera_info")
    with Writer(path) as w:
        types = ("sensor_msgs/msg/Image", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo")
        c = [w.add_connection(t, m, typestore=ts) for t, m in zip(topics, types)]
        for conn, t, msg, m in ((c[0], tc, image(tc, color, "rgb8"), types[0]),
                                (c[2], tc, info, types[2]),
                                (c[1], td, image(td, depth, "16UC1"), types[1])):
            w.write(conn, t, ts.serialize_ros1(msg, m))
    (item,) = list(RosBagSource(path, *topics))
    assert item.ok and item.frame.intrinsics == CAM
    np.testing.assert_array_equal(item.frame.color, color)
