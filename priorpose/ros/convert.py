"""Between ROS messages and priorpose's types: images and camera info in, poses out.

Incoming (``sensor_msgs/msg/Image``, ``sensor_msgs/msg/CameraInfo``, ROS 2 or ROS 1 field
names): colour ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` to ``(H, W, 3)`` uint8 RGB; depth
``16UC1`` (mm, realsense-ros's) or ``32FC1`` (m) to metres, registered to the colour camera;
camera info ``k`` (row-major 3x3, px) to :class:`~priorpose.CameraIntrinsics`.

Outgoing, per frame, from the objects of a :func:`~priorpose.estimator.stream.predict_frames`
record (only those whose status is ``ok``), all in the colour image's frame (its header's
``frame_id``, the colour optical frame: x right, y down, z forward, REP 103/105), metres:

- ``vision_msgs/msg/Detection3DArray``: per object ``bbox.center`` the pose (position ``t``,
  orientation the rotation NOCS -> camera as a quaternion), ``bbox.size`` the metric size
  ``s`` (m, along the object's x, y, z axes), one ``results[]`` with ``hypothesis.class_id``
  (the category), ``hypothesis.score`` (the pose's score), ``pose`` the same pose (covariance
  zero: not estimated), ``id`` the track id (``--track``) or the object's index in the frame;
- ``tf2_msgs/msg/TFMessage``: one transform per object, parent the optical frame, child
  ``<class>_<id>`` (:func:`object_frame_id`);
- ``visualization_msgs/msg/MarkerArray``: a ``DELETEALL`` first (last frame's markers go; its
  id is 0 and ignored), then per object ``k`` (the object's index in the record's objects),
  all in namespace ``priorpose``, ids ``5k`` to ``5k + 4`` (unique in a frame, the same for
  the same index from frame to frame):

  - ``5k`` a ``CUBE``: the box, at the pose, ``scale`` the size ``s``, half transparent;
  - ``5k + 1`` a ``TEXT_VIEW_FACING`` label ``<class> <id> (<score>)`` above the box;
  - ``5k + 2``, ``5k + 3``, ``5k + 4`` an ``ARROW`` each: the object's x (red), y (green) and
    z (blue) axes, RViz's colours. An ``ARROW`` given by a pose (no ``points``) starts at the
    pose's position and points along the pose's own +x; ``scale.x`` is its length (0.77 of it
    shaft, 0.23 head), ``scale.y`` and ``scale.z`` the shaft's diameters across (the head is
    twice as wide). So each arrow sits at the object's centre ``t`` with orientation
    ``R @ A_i``, ``A_i`` a fixed rotation that turns +x onto axis ``i`` (:data:`AXIS_TO_X`):
    its +x is the column ``R[:, i]``. Length :data:`AXIS_LENGTH_FRACTION` x ``max(s)``, the
    same for the three (the axes of ``draw_poses``' overlay), at least 1 cm; diameter
    :data:`AXIS_DIAMETER_FRACTION` of the length, within :data:`AXIS_DIAMETER_M`.

With a gripper (:class:`~priorpose.grasp.Gripper`, ``predict --bag ... --grasp``), also:

- ``geometry_msgs/msg/PoseArray``: the grasp candidates of every ok object
  (:func:`object_grasps`: :func:`~priorpose.grasp.grasp_candidates` of the object's pose), in
  the order of the objects, then the planner's (best first); each pose is the TCP frame of
  :mod:`priorpose.grasp` (origin between the finger pads, +z the approach, +y the closing
  axis) in the colour optical frame. The planner's camera frame is the frame of the object
  poses (the colour camera's OpenCV frame, which is the optical frame), so
  ``T_cam_from_grasp`` goes into the message unchanged. Objects of a category without grasp
  templates, or with a zero extent, have none. The support-plane filter of
  ``grasp_candidates`` is not applied: the record does not keep the table's plane (every
  template approaches horizontally or down the object's y axis, so for an upright object
  the filter would drop nothing).
"""

from __future__ import annotations

import warnings
import zlib
from typing import Any, NamedTuple

import numpy as np

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose
from priorpose.errors import FrameSourceError, InvalidInputError
from priorpose.grasp import GRASP_TEMPLATES, GraspCandidate, Gripper, grasp_candidates

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "PoseMessages",
    "color_from_image",
    "depth_from_image",
    "intrinsics_from_camera_info",
    "frame_from_messages",
    "stamp_ns",
    "object_frame_id",
    "object_id",
    "object_grasps",
    "pose_messages",
    "AXIS_TO_X",
    "AXIS_LENGTH_FRACTION",
    "AXIS_DIAMETER_FRACTION",
    "AXIS_DIAMETER_M",
]

#: Colour encodings read (``sensor_msgs/image_encodings``): name -> (channels, RGB order).
COLOR_ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)),
                   "bgra8": (4, (2, 1, 0))}
#: Depth encodings read: name -> (dtype, units per metre).
DEPTH_ENCODINGS = {"16UC1": (np.uint16, 1000.0), "32FC1": (np.float32, 1.0)}


class PoseMessages(NamedTuple):
    """The messages of one frame (rosbags message objects, ROS 2 Humble types)."""

    detections: Any  #: vision_msgs/msg/Detection3DArray
    tf: Any  #: tf2_msgs/msg/TFMessage
    markers: Any  #: visualization_msgs/msg/MarkerArray
    grasps: Any = None  #: geometry_msgs/msg/PoseArray with a gripper, else None


def _pixels(msg: Any, dtype: Any, channels: int, what: str) -> np.ndarray:
    """``(H, W)`` or ``(H, W, C)`` array of an Image message, honouring ``step`` (row padding)
    and ``is_bigendian``."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = w * channels * dt.itemsize
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if h == 0 or w == 0 or step < row or data.size < step * (h - 1) + row:
        raise InvalidInputError(
            f"{what} image message is truncated: {w}x{h} {msg.encoding} needs rows of {row} "
            f"bytes (step {step}) but it holds {data.size} bytes")
    if data.size < step * h:  # a last row without its padding
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = data[: step * h].reshape(h, step)[:, :row]
    px = np.ascontiguousarray(rows).view(dt).reshape((h, w, channels) if channels > 1 else (h, w))
    return px.astype(np.dtype(dtype).newbyteorder("="), copy=False)


def color_from_image(msg: Any) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of a colour ``sensor_msgs/Image``.

    Raises:
        InvalidInputError: an encoding outside :data:`COLOR_ENCODINGS`, or truncated data.
    """
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS:
        raise InvalidInputError(f"colour image encoding {enc!r} is not supported; supported: "
                                f"{list(COLOR_ENCODINGS)}")
    channels, order = COLOR_ENCODINGS[enc]
    px = _pixels(msg, np.uint8, channels, "colour")
    return np.ascontiguousarray(px[..., list(order)])


def depth_from_image(msg: Any) -> tuple[np.ndarray, float]:
    """The pixels of a depth ``sensor_msgs/Image`` and their units per metre.

    Returns:
        ``(depth, depth_scale)``: ``(H, W)`` uint16 mm and 1000 for ``16UC1``, float32 m and
        1 for ``32FC1`` (0 or NaN: no depth); ``depth / depth_scale`` is metres.

    Raises:
        InvalidInputError: an encoding outside :data:`DEPTH_ENCODINGS`, or truncated data.
    """
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise InvalidInputError(f"depth image encoding {enc!r} is not supported; supported: "
                                f"{list(DEPTH_ENCODINGS)} (mm and m)")
    dtype, scale = DEPTH_ENCODINGS[enc]
    return _pixels(msg, dtype, 1, "depth"), scale


def _field(msg: Any, *names: str) -> Any:
    for n in names:  # ROS 2 lower-case names, ROS 1 upper-case ones
        if hasattr(msg, n):
            return getattr(msg, n)
    raise InvalidInputError(f"{type(msg).__name__} has none of the fields {list(names)}")


def intrinsics_from_camera_info(msg: Any) -> CameraIntrinsics:
    """The pinhole camera of a ``sensor_msgs/CameraInfo``: ``k`` (row-major 3x3, px),
    ``width``, ``height``. Non-zero distortion coefficients are ignored with a warning
    (realsense-ros's aligned depth is registered to the colour image as it is published).

    Raises:
        InvalidInputError: an all-zero ``k`` (an uncalibrated camera) or a malformed one.
    """
    k = np.asarray(_field(msg, "k", "K"), dtype=np.float64).reshape(-1)
    if k.size != 9 or not np.any(k):
        raise InvalidInputError(f"camera info has no calibration: k = {k.tolist()}")
    d = np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1)
    if np.any(d != 0):
        warnings.warn(f"camera info distortion {msg.distortion_model!r} {d.tolist()} is "
                      "ignored: priorpose models a pinhole camera", stacklevel=2)
    return CameraIntrinsics.from_matrix(k.reshape(3, 3), int(msg.width), int(msg.height))


def frame_from_messages(color_msg: Any, depth_msg: Any, info_msg: Any) -> RGBDFrame:
    """An :class:`~priorpose.RGBDFrame` of a colour image, its aligned depth and the colour
    camera's info (depth registered to colour, pixel for pixel).

    Raises:
        InvalidInputError: an unsupported encoding, truncated data, colour and depth of
            different sizes (``FrameSourceError``: is the depth topic the aligned one?), or
            camera info for another image size.
    """
    color = color_from_image(color_msg)
    depth, scale = depth_from_image(depth_msg)
    if depth.shape != color.shape[:2]:
        raise FrameSourceError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} but colour is "
            f"{color.shape[1]}x{color.shape[0]}: the depth must be aligned to the colour "
            "camera (realsense-ros: align_depth.enable:=true, topic "
            "aligned_depth_to_color/image_raw)")
    return RGBDFrame.from_arrays(color, depth, intrinsics_from_camera_info(info_msg),
                                 depth_scale=scale)


def stamp_ns(header: Any) -> int:
    """A header's stamp in integer nanoseconds (``sec * 1e9 + nanosec``)."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def object_id(obj: dict[str, Any], index: int) -> str:
    """The ``Detection3D.id`` of a record's object: its ``track_id`` when tracked, else its
    index in the frame's objects."""
    tid = obj.get("track_id")
    return str(tid if tid is not None else index)


def object_frame_id(category: str, ident: str) -> str:
    """The TF child frame of an object: ``<class>_<id>`` (``mug_3``)."""
    return f"{category}_{ident}"


#: RViz colours (r, g, b) of the boxes; a category picks one by a hash of its name.
_PALETTE = ((0.90, 0.30, 0.25), (0.25, 0.65, 0.90), (0.30, 0.80, 0.40), (0.95, 0.75, 0.20),
            (0.70, 0.45, 0.90), (0.95, 0.55, 0.75), (0.55, 0.85, 0.85), (0.80, 0.80, 0.80))


#: Per axis ``i`` (x, y, z), the ``(3, 3)`` rotation ``A_i`` with ``A_i @ [1, 0, 0] = e_i``: an
#: ARROW marker points along its pose's +x, so the arrow of the object's axis ``i`` has the
#: orientation ``R @ A_i`` (identity; a quarter turn about z; a quarter turn about -y).
AXIS_TO_X: tuple[np.ndarray, ...] = (
    np.eye(3),
    np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
)
#: Length of the axis arrows as a fraction of the largest extent ``max(s)`` (half of it: the
#: longest axis ends on the box's face, the shorter ones reach out of it).
AXIS_LENGTH_FRACTION = 0.5
#: Shaft diameter of the axis arrows as a fraction of their length ...
AXIS_DIAMETER_FRACTION = 0.08
#: ... clipped to this range (m); the head is twice as wide, 0.23 of the length long (RViz).
AXIS_DIAMETER_M = (0.002, 0.01)
#: RViz's axis colours (r, g, b): x red, y green, z blue.
_AXIS_RGB = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: Markers per object: CUBE, TEXT_VIEW_FACING, three ARROWs (ids ``5k`` .. ``5k + 4``).
_MARKERS_PER_OBJECT = 5


def _quaternion(rotation: Any) -> np.ndarray:
    """(x, y, z, w) of a 3x3 rotation (ROS order)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rotation, dtype=np.float64)).as_quat()


def object_grasps(objects: list[dict[str, Any]],
                  gripper: Gripper) -> list[tuple[int, GraspCandidate]]:
    """The grasp candidates of a record's ok objects, in the colour camera's frame.

    Args:
        objects: a :func:`~priorpose.estimator.stream.predict_frames` record's ``objects``
            (``category``, ``status``, ``score``, ``rotation`` 3x3 NOCS -> camera,
            ``translation_m`` (m), ``size_m`` (m)).
        gripper: the gripper the candidates are filtered for.

    Returns:
        ``(k, candidate)`` pairs, ``k`` the object's index in ``objects``: by object, then
        best first (:func:`~priorpose.grasp.grasp_candidates` of the object's pose, no
        support plane); ``candidate.T_cam_from_grasp`` ``(4, 4)`` is the TCP frame in the
        camera frame of the poses (the colour optical frame), metres. Objects that are not
        ``ok``, of a category without grasp templates
        (:data:`~priorpose.grasp.GRASP_TEMPLATES`) or with an extent of zero have none.
    """
    out: list[tuple[int, GraspCandidate]] = []
    for k, obj in enumerate(objects):
        if obj.get("status") != "ok" or obj["category"] not in GRASP_TEMPLATES:
            continue
        size = np.asarray(obj["size_m"], dtype=np.float64)
        if not np.all(size > 0):
            continue
        pose = ObjectPose(str(obj["category"]), np.asarray(obj["rotation"], dtype=np.float64),
                          np.asarray(obj["translation_m"], dtype=np.float64), size,
                          score=float(obj["score"]))
        out.extend((k, c) for c in grasp_candidates(pose, gripper))
    return out


def pose_messages(store: Any, stamp: tuple[int, int], frame_id: str,
                  objects: list[dict[str, Any]], gripper: Gripper | None = None) -> PoseMessages:
    """The Detection3DArray, TFMessage, MarkerArray (and PoseArray of grasps) of one frame
    (module docstring).

    Args:
        store: the type store (:func:`~priorpose.ros.messages.ros_typestore`).
        stamp: the colour image's header stamp, ``(sec, nanosec)``.
        frame_id: the colour image's header ``frame_id`` (the colour optical frame).
        objects: a :func:`~priorpose.estimator.stream.predict_frames` record's ``objects``
            (``category``, ``status``, ``score``, ``rotation`` 3x3 NOCS -> camera,
            ``translation_m``, ``size_m``, ``track_id`` with a tracker); objects whose status
            is not ``ok`` are left out. ``id`` / the TF child / the marker ids keep the
            object's index in this list.
        gripper: plan grasps for this gripper (:func:`object_grasps`) and return them as
            ``grasps``, a ``geometry_msgs/msg/PoseArray`` with the same header; None: no
            planning, ``grasps`` is None.
    """
    T = store.types
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=int(stamp[0]), nanosec=int(stamp[1])),
        frame_id=frame_id)
    Vec, Point, Quat = (T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"],
                        T["geometry_msgs/msg/Quaternion"])
    Pose = T["geometry_msgs/msg/Pose"]
    Color = T["std_msgs/msg/ColorRGBA"]
    Marker = T["visualization_msgs/msg/Marker"]
    forever = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)

    def marker(mid: int, kind: int, pose: Any, scale: Any, rgba: tuple[float, ...],
               text: str = "", action: int = 0) -> Any:
        return Marker(
            header=header, ns="priorpose", id=mid, type=kind, action=action, pose=pose,
            scale=scale, color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
            lifetime=forever, frame_locked=False, points=[], colors=[], texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=header, format="",
                                                         data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text=text, mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="",
                                                           data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False)

    def ros_pose(t: Any, rotation: Any) -> Any:
        q = [float(v) for v in _quaternion(rotation)]
        return Pose(position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                    orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]))

    identity = Pose(position=Point(x=0.0, y=0.0, z=0.0), orientation=Quat(x=0.0, y=0.0, z=0.0,
                                                                          w=1.0))
    detections, transforms = [], []
    markers = [marker(0, Marker.CUBE, identity, Vec(x=1.0, y=1.0, z=1.0), (0, 0, 0, 0),
                      action=Marker.DELETEALL)]
    for k, obj in enumerate(objects):
        if obj.get("status") != "ok":
            continue
        ident = object_id(obj, k)
        t = [float(v) for v in obj["translation_m"]]
        s = [float(v) for v in obj["size_m"]]
        R = np.asarray(obj["rotation"], dtype=np.float64)
        pose = ros_pose(t, R)
        q = pose.orientation
        hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id=str(obj["category"]),
                                                             score=float(obj["score"])),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                          covariance=np.zeros(36)))
        detections.append(T["vision_msgs/msg/Detection3D"](
            header=header, results=[hyp],
            bbox=T["vision_msgs/msg/BoundingBox3D"](center=pose, size=Vec(x=s[0], y=s[1], z=s[2])),
            id=ident))
        transforms.append(T["geometry_msgs/msg/TransformStamped"](
            header=header, child_frame_id=object_frame_id(str(obj["category"]), ident),
            transform=T["geometry_msgs/msg/Transform"](
                translation=Vec(x=t[0], y=t[1], z=t[2]),
                rotation=Quat(x=q.x, y=q.y, z=q.z, w=q.w))))
        base = _MARKERS_PER_OBJECT * k
        rgb = _PALETTE[zlib.crc32(str(obj["category"]).encode()) % len(_PALETTE)]
        markers.append(marker(base, Marker.CUBE, pose, Vec(x=s[0], y=s[1], z=s[2]),
                              (*rgb, 0.5)))
        # the label above the box: "up" in the optical frame is -y
        above = Pose(position=Point(x=t[0], y=t[1] - 0.5 * float(np.linalg.norm(s)) - 0.02,
                                    z=t[2]), orientation=identity.orientation)
        markers.append(marker(base + 1, Marker.TEXT_VIEW_FACING, above,
                              Vec(x=0.0, y=0.0, z=0.03), (1.0, 1.0, 1.0, 1.0),
                              text=f"{obj['category']} {ident} ({float(obj['score']):.2f})"))
        length = max(AXIS_LENGTH_FRACTION * max(s), 0.01)
        diameter = float(np.clip(AXIS_DIAMETER_FRACTION * length, *AXIS_DIAMETER_M))
        for i, (A, rgb_axis) in enumerate(zip(AXIS_TO_X, _AXIS_RGB)):
            markers.append(marker(base + 2 + i, Marker.ARROW, ros_pose(t, R @ A),
                                  Vec(x=length, y=diameter, z=diameter), (*rgb_axis, 1.0)))
    grasps = None
    if gripper is not None:
        grasps = T["geometry_msgs/msg/PoseArray"](
            header=header, poses=[ros_pose(c.T_cam_from_grasp[:3, 3], c.T_cam_from_grasp[:3, :3])
                                  for _, c in object_grasps(objects, gripper)])
    return PoseMessages(
        T["vision_msgs/msg/Detection3DArray"](header=header, detections=detections),
        T["tf2_msgs/msg/TFMessage"](transforms=transforms),
        T["visualization_msgs/msg/MarkerArray"](markers=markers), grasps)
