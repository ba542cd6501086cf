"""priorpose-geometric: a training-free pose backend that aligns the category prior by ICP.

Installing the package makes the backend available to priorpose as ``"geometric"`` through the
``priorpose`` entry point; nothing in priorpose refers to this package by name.
"""

from priorpose_geometric.backend import GeometricBackend, GeometricConfig
from priorpose_geometric.support import SupportPlane, estimate_support_plane

__all__ = ["GeometricBackend", "GeometricConfig", "SupportPlane", "estimate_support_plane"]
