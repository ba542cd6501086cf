"""Pose refinement: the Open3D ICP refiner (its similarity maths is in priorpose.geometry)."""

from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig, model_points_cam

__all__ = ["IcpRefiner", "IcpRefinerConfig", "model_points_cam"]
