"""Pictures of results: 3D boxes and axes drawn on the colour image."""

from priorpose.viz.overlay import draw_poses

__all__ = ["draw_poses"]
