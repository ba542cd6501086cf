"""ROS 2 without ROS installed: bags in, poses out as vision_msgs (docs/ros.md).

- :class:`~priorpose.ros.source.RosBagSource`: a frame source over a rosbag2 (``.mcap``,
  ``.db3``) or ROS 1 bag's colour, aligned depth and camera info topics (realsense-ros's by
  default), paired by header stamp.
- :class:`~priorpose.ros.node.PoseNode`: messages in, ``Detection3DArray`` + ``TFMessage`` +
  ``MarkerArray`` (+ a ``PoseArray`` of grasp candidates with a gripper) out; the logic of a
  live node, with no transport.
- :class:`~priorpose.ros.bag.PoseBagWriter`: those messages into a new rosbag2 bag.

Needs ``rosbags`` (``pip install 'priorpose[ros]'``); importing this package does not.
"""

__all__ = ["RosBagSource", "PoseNode", "PoseBagWriter", "ros_typestore"]


def __getattr__(name: str):  # lazy: each submodule imports rosbags (or torch) when used
    if name == "RosBagSource":
        from priorpose.ros.source import RosBagSource

        return RosBagSource
    if name == "PoseNode":
        from priorpose.ros.node import PoseNode

        return PoseNode
    if name == "PoseBagWriter":
        from priorpose.ros.bag import PoseBagWriter

        return PoseBagWriter
    if name == "ros_typestore":
        from priorpose.ros.messages import ros_typestore

        return ros_typestore
    raise AttributeError(name)
