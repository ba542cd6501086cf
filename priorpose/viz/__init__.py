"""Pictures of results: 3D boxes and axes, and posed shapes, drawn on the colour image."""

from priorpose.viz.overlay import draw_poses
from priorpose.viz.points import draw_model_points

__all__ = ["draw_model_points", "draw_poses"]
