"""ROS 2 message types for bags and nodes: the rosbags type store with vision_msgs registered.

``rosbags`` (pure Python, ``pip install 'priorpose[ros]'``) ships the ROS 2 Humble message
types of ``common_interfaces`` (``sensor_msgs``, ``geometry_msgs`` with the ``PoseArray`` of
the grasps, ``tf2_msgs``, ``visualization_msgs``) but not ``vision_msgs``, which has no Python
wheel. Its message definitions are registered here from the field lists of the official
``.msg`` files (ros-perception/vision_msgs, the ``ros2`` branch, release 4.1.1, what Humble
and later ship; ``ObjectHypothesis`` has carried ``string class_id`` since the ROS 2
releases; ``Detection3D`` has no ``source_cloud`` there).

    >>> from priorpose.ros.messages import ros_typestore   # doctest: +SKIP
    >>> Detection3DArray = ros_typestore().types["vision_msgs/msg/Detection3DArray"]
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from priorpose.errors import ConfigError

__all__ = ["VISION_MSGS", "ros_typestore", "require_rosbags"]

#: The vision_msgs message definitions priorpose writes, name -> .msg field list (vision_msgs
#: 4.1.1; comments and constants left out).
VISION_MSGS: dict[str, str] = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"),
    "vision_msgs/msg/Detection3DArray": (
        "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n"),
}


def require_rosbags() -> None:
    """Raise a :class:`~priorpose.errors.ConfigError` naming the install line when ``rosbags``
    is missing."""
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ConfigError("reading and writing ROS bags needs rosbags: "
                          "pip install 'priorpose[ros]'") from None


@lru_cache(maxsize=1)
def ros_typestore() -> Any:
    """The ROS 2 Humble type store of ``rosbags`` with :data:`VISION_MSGS` registered.

    Returns:
        a ``rosbags.typesys.store.Typestore``: ``.types[name]`` are the message classes
        (``"sensor_msgs/msg/Image"``, ``"vision_msgs/msg/Detection3DArray"``, ...),
        ``.serialize_cdr(msg, name)`` / ``.deserialize_cdr(raw, name)`` their CDR bytes.

    Raises:
        ConfigError: rosbags is not installed.
    """
    require_rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
