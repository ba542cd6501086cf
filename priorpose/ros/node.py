"""The transport-free half of a ROS node: :class:`PoseNode` turns messages into messages.

A live ROS 2 node (rclpy) and ``priorpose predict --bag`` share it: the node's callbacks hand
it the synchronised colour image, aligned depth image and colour camera info, and publish the
messages it returns (the grasps' ``PoseArray`` too when it has a gripper); the bag writer hands
it the records of ``predict``'s own loop (:func:`~priorpose.estimator.stream.predict_frames`,
which :meth:`PoseNode.on_frame` runs too, one frame at a time). Nothing here imports rclpy:
the messages are ``rosbags`` message objects of the ROS 2 Humble types
(:func:`~priorpose.ros.messages.ros_typestore`), which a wrapper serialises
(``typestore.serialize_cdr``) or copies field by field into rclpy's.

    node = PoseNode(PoseEstimator.from_config(), gripper=Gripper.panda())
    detections, tf, markers, grasps = node.on_frame(color_msg, depth_msg, info_msg)
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from priorpose.errors import InvalidInputError
from priorpose.estimator.estimator import PoseEstimator
from priorpose.estimator.stream import predict_frames
from priorpose.grasp import Gripper
from priorpose.ros.convert import PoseMessages, frame_from_messages, pose_messages
from priorpose.ros.messages import ros_typestore
from priorpose.sources.base import FrameSource, TimedFrame
from priorpose.tracking import PoseTracker

__all__ = ["PoseNode"]


class _OneAtATime(FrameSource):
    """A frame source fed one frame per step, so that ``predict_frames`` runs unchanged
    (with its tracker state) across calls."""

    name = "ros"

    def __init__(self) -> None:
        self.pending: TimedFrame | None = None
        self.intrinsics = None  # type: ignore[assignment]  # set with each frame

    def __iter__(self) -> Iterator[TimedFrame]:
        while self.pending is not None:
            item, self.pending = self.pending, None
            yield item


class PoseNode:
    """Colour + aligned depth + camera info in; Detection3DArray, TFMessage, MarkerArray (and
    a PoseArray of grasps) out.

    Args:
        estimator: the estimator (its segmenter proposes the objects).
        tracker: a :class:`~priorpose.PoseTracker` on ``estimator`` to follow the objects from
            frame to frame (``id`` = track id), or None to estimate each frame on its own
            (``id`` = the object's index in the frame).
        gripper: plan grasps for this gripper (:class:`~priorpose.grasp.Gripper`, e.g.
            ``Gripper.panda()``): the messages' ``grasps`` is then a
            ``geometry_msgs/msg/PoseArray`` of every ok object's candidates, TCP poses in the
            colour optical frame (:func:`~priorpose.ros.convert.object_grasps`); None (the
            default): no planning, ``grasps`` is None.

    Attributes:
        gripper: the ``gripper`` argument.
        last_record: the :func:`~priorpose.estimator.stream.predict_frames` record of the last
            :meth:`on_frame` (objects, timings in ms), or None.
        stats: ``frames`` (frames handed in), ``failed`` (frames that raised),
            ``last_ms`` (the last frame's wall time in :meth:`on_frame`, conversion included).
    """

    def __init__(self, estimator: PoseEstimator, tracker: PoseTracker | None = None,
                 gripper: Gripper | None = None):
        self.estimator = estimator
        self.tracker = tracker
        self.gripper = gripper
        self.typestore = ros_typestore()
        self._source = _OneAtATime()
        self._stream: Iterator[dict[str, Any]] | None = None
        self.last_record: dict[str, Any] | None = None
        self.stats = {"frames": 0, "failed": 0, "last_ms": 0.0}

    def on_frame(self, color_msg: Any, depth_msg: Any, info_msg: Any) -> PoseMessages:
        """Estimate the poses of one synchronised frame.

        Args:
            color_msg: ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8), whose header
                (stamp, ``frame_id``: the colour optical frame) the outputs carry.
            depth_msg: ``sensor_msgs/msg/Image`` aligned to the colour image, 16UC1 (mm) or
                32FC1 (m), the same size.
            info_msg: the colour camera's ``sensor_msgs/msg/CameraInfo``.

        Returns:
            ``(detections, tf, markers, grasps)``: ``vision_msgs/msg/Detection3DArray``,
            ``tf2_msgs/msg/TFMessage``, ``visualization_msgs/msg/MarkerArray``, and with a
            gripper ``geometry_msgs/msg/PoseArray`` (else None) (:mod:`priorpose.ros.convert`);
            poses in the colour optical frame, metres.

        Raises:
            InvalidInputError: the messages cannot be read (encoding, sizes, calibration:
                their own typed error), or the frame failed as a whole (the message names the
                error's type).
        """
        t0 = time.perf_counter()
        self.stats["frames"] += 1
        try:
            frame = frame_from_messages(color_msg, depth_msg, info_msg)
            h = color_msg.header
            stamp = int(h.stamp.sec) + 1e-9 * int(h.stamp.nanosec)
            index = self.stats["frames"] - 1
            self._source.pending = TimedFrame(index, stamp, "device", ("color", "depth"),
                                              frame=frame)
            self._source.intrinsics = frame.intrinsics
            if self._stream is None:
                self._stream = predict_frames(self.estimator, self._source,
                                              tracker=self.tracker)
            rec = next(self._stream)
            self.last_record = rec
            if not rec["ok"]:
                raise InvalidInputError(f"frame failed: {rec['error']['type']}: "
                                        f"{rec['error']['message']}")
            return self.on_record(rec, (int(h.stamp.sec), int(h.stamp.nanosec)),
                                  str(h.frame_id))
        except Exception:
            self.stats["failed"] += 1
            raise
        finally:
            self.stats["last_ms"] = 1e3 * (time.perf_counter() - t0)

    def on_record(self, record: dict[str, Any], stamp: tuple[int, int],
                  frame_id: str) -> PoseMessages:
        """The messages of a ``predict_frames`` record (what the bag writer calls), with the
        grasps of :attr:`gripper` when it is set.

        Args:
            record: one record of :func:`~priorpose.estimator.stream.predict_frames`.
            stamp: the colour image's header stamp, ``(sec, nanosec)``.
            frame_id: the colour image's header ``frame_id``.
        """
        return pose_messages(self.typestore, stamp, frame_id, record["objects"], self.gripper)
