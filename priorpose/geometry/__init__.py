"""Geometry helpers shared by backends, data, evaluation and grasping (numpy, float64)."""

from priorpose.geometry.pnp import PnPResult, solve_pnp
from priorpose.geometry.pose_error import PoseError, pose_error
from priorpose.geometry.pose_update import (
    closest_rotation_about_y,
    fit_similarity_about_axis,
    invert_similarity,
    split_similarity,
)
from priorpose.geometry.rotations import (
    geodesic_angle_deg,
    random_rotation,
    rotation_about_axis,
    y_axis_angle_deg,
)
from priorpose.geometry.sampling import farthest_point_sampling
from priorpose.geometry.similarity import RansacSimilarity, SimilarityTransform, ransac_umeyama, umeyama

__all__ = [
    "closest_rotation_about_y",
    "fit_similarity_about_axis",
    "invert_similarity",
    "split_similarity",
    "PoseError",
    "pose_error",
    "farthest_point_sampling",
    "geodesic_angle_deg",
    "random_rotation",
    "rotation_about_axis",
    "y_axis_angle_deg",
    "SimilarityTransform",
    "umeyama",
    "RansacSimilarity",
    "ransac_umeyama",
    "PnPResult",
    "solve_pnp",
]
