"""Writing the poses of a bag's frames into a new rosbag2 bag: :class:`PoseBagWriter`.

Topics (:data:`OUTPUT_TOPICS`): ``/priorpose/detections`` (``vision_msgs/msg/Detection3DArray``),
``/tf`` (``tf2_msgs/msg/TFMessage``), ``/priorpose/markers``
(``visualization_msgs/msg/MarkerArray``) and, with ``grasps=True`` only (``predict --bag ...
--grasp``), ``/priorpose/grasps`` (``geometry_msgs/msg/PoseArray``). Each message is written
at the colour image's header stamp (ns), so the output bag plays back in step with the input;
the message definitions are stored in the bag (rosbags' reader needs no type store to read
it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from priorpose.errors import InvalidInputError
from priorpose.ros.convert import PoseMessages
from priorpose.ros.messages import ros_typestore

__all__ = ["PoseBagWriter", "OUTPUT_TOPICS", "STORAGES"]

#: Output topic per message: field of :class:`~priorpose.ros.convert.PoseMessages` ->
#: (topic, type). ``grasps`` is written only by a writer made with ``grasps=True``.
OUTPUT_TOPICS = {"detections": ("/priorpose/detections", "vision_msgs/msg/Detection3DArray"),
                 "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
                 "markers": ("/priorpose/markers", "visualization_msgs/msg/MarkerArray"),
                 "grasps": ("/priorpose/grasps", "geometry_msgs/msg/PoseArray")}
#: rosbag2 storage plugins written.
STORAGES = ("mcap", "sqlite3")


class PoseBagWriter:
    """A rosbag2 bag (a new folder) of :class:`~priorpose.ros.convert.PoseMessages`.

    Args:
        path: the bag folder to create (it must not exist: rosbag2 bags are not appended to).
        storage: ``"mcap"`` or ``"sqlite3"`` (``.db3``).
        grasps: also write ``/priorpose/grasps`` (each frame's ``PoseMessages.grasps``, a
            ``geometry_msgs/msg/PoseArray``); False: that topic is not in the bag.

    Use as a context manager; :meth:`write` each frame's messages.

    Attributes:
        topics: the fields written, field -> (topic, type) (:data:`OUTPUT_TOPICS`).
        count: frames written.

    Raises:
        InvalidInputError: ``path`` exists, or an unknown storage.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", grasps: bool = False):
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in STORAGES:
            raise InvalidInputError(f"bag storage {storage!r} is not known; known: {list(STORAGES)}")
        self.path = Path(path)
        if self.path.exists():
            raise InvalidInputError(f"output bag {self.path} exists already: rosbag2 bags are "
                                    "written to a new folder (remove it or pass another)")
        self.typestore = ros_typestore()
        self.topics = {f: v for f, v in OUTPUT_TOPICS.items() if grasps or f != "grasps"}
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._conns: dict[str, Any] = {}
        self.count = 0

    def __enter__(self) -> PoseBagWriter:
        self._writer.open()
        for field, (topic, msgtype) in self.topics.items():
            self._conns[field] = self._writer.add_connection(topic, msgtype,
                                                             typestore=self.typestore)
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def write(self, messages: PoseMessages, stamp_ns: int) -> None:
        """Write one frame's messages (three, or four with ``grasps``) at ``stamp_ns`` (the
        colour header stamp, ns).

        Raises:
            InvalidInputError: a writer with ``grasps`` given messages without them (a
                :class:`~priorpose.ros.node.PoseNode` without a gripper).
        """
        if "grasps" in self.topics and messages.grasps is None:
            raise InvalidInputError("this bag has a /priorpose/grasps topic but the frame's "
                                    "messages have no grasps: make them with a gripper")
        for field, (_, msgtype) in self.topics.items():
            raw = self.typestore.serialize_cdr(getattr(messages, field), msgtype)
            self._writer.write(self._conns[field], stamp_ns, raw)
        self.count += 1
