"""priorpose-geometric: a training-free pose backend that aligns the category prior by ICP.

Installing the package makes the backend available to priorpose as ``"geometric"`` through the
``priorpose`` entry point; nothing in priorpose refers to this package by name. Its support
plane and registration live in priorpose (:mod:`priorpose.refine.support_plane`,
:mod:`priorpose.refine.shape_fit`), shared with the ``align`` refiner.
"""

from priorpose_geometric.backend import GeometricBackend, GeometricConfig

__all__ = ["GeometricBackend", "GeometricConfig"]
