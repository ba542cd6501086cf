"""Pose refinement: the Open3D ICP refiner, the ``align`` search and their shared machinery."""

from priorpose.refine.align import AlignConfig, AlignRefiner
from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig, model_points_cam
from priorpose.refine.shape_fit import ShapeAligner, ShapeFit, ShapeFitConfig
from priorpose.refine.support_plane import (
    SupportPlane,
    estimate_support_plane,
    refit_support_plane,
)

__all__ = ["AlignConfig", "AlignRefiner", "IcpRefiner", "IcpRefinerConfig", "model_points_cam",
           "ShapeAligner", "ShapeFit", "ShapeFitConfig", "SupportPlane", "estimate_support_plane",
           "refit_support_plane"]
