"""The plugin module named by the ``priorpose`` entry point: registers the ``geometric`` backend.

priorpose imports this module through the entry point
``[project.entry-points.priorpose] geometric = "priorpose_geometric.plugin"`` and calls every
function marked with ``priorpose.plugin.hookimpl`` whose name is a hook of
:mod:`priorpose.plugin.spec`.
"""

from __future__ import annotations

from priorpose.plugin import BuildContext, Registry, hookimpl

from priorpose_geometric.backend import GeometricBackend, GeometricConfig

__all__ = ["build_geometric_backend", "priorpose_register_backends"]


def build_geometric_backend(
    context: BuildContext,
    n_yaw: int = 12,
    use_support_plane: bool = True,
    icp_distances: tuple[float, ...] = (0.15, 0.08, 0.04, 0.02),
    icp_iterations: int = 30,
    max_points: int = 600,
    min_points: int = 30,
    outlier_neighbors: int = 20,
    outlier_std_ratio: float = 2.0,
    score_distance: float = 0.04,
    free_space_weight: float = 1.0,
) -> GeometricBackend:
    """Build the backend; every keyword is a :class:`GeometricConfig` field.

    Because the signature lists the parameters explicitly, the registry rejects unknown keys
    with a ``ConfigError`` that names these valid ones.
    """
    config = GeometricConfig(
        n_yaw=n_yaw, use_support_plane=use_support_plane, icp_distances=tuple(icp_distances),
        icp_iterations=icp_iterations, max_points=max_points, min_points=min_points,
        outlier_neighbors=outlier_neighbors, outlier_std_ratio=outlier_std_ratio,
        score_distance=score_distance, free_space_weight=free_space_weight,
    )
    return GeometricBackend(context.priors, config, seed=context.seed)


@hookimpl
def priorpose_register_backends(registry: Registry) -> None:
    """Add the ``geometric`` backend to priorpose's backend registry."""
    registry.register(
        "geometric", build_geometric_backend,
        description="training-free: scaled ICP of the category prior (classical baseline)",
    )
