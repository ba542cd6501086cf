"""Pictures of results: 3D boxes and axes, posed shapes and grasps drawn on the colour image,
and the interactive 3D viewer of an evaluation (:mod:`priorpose.viz.viewer`)."""

from priorpose.viz.colors import CATEGORY_COLORS, category_color
from priorpose.viz.overlay import draw_grasp, draw_poses
from priorpose.viz.points import SHAPES_TITLE, draw_model_points

__all__ = ["CATEGORY_COLORS", "SHAPES_TITLE", "category_color", "draw_grasp", "draw_model_points",
           "draw_poses"]
