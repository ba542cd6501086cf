"""Pose refinement: the Open3D ICP refiner and the pose-update maths it shares."""

from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig, model_points_cam
from priorpose.refine.update import (
    closest_rotation_about_y,
    fit_similarity_about_axis,
    invert_similarity,
    split_similarity,
)

__all__ = [
    "IcpRefiner",
    "IcpRefinerConfig",
    "closest_rotation_about_y",
    "fit_similarity_about_axis",
    "invert_similarity",
    "model_points_cam",
    "split_similarity",
]
