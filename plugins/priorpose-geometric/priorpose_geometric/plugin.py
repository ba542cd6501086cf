"""The plugin module named by the ``priorpose`` entry point: registers the ``geometric`` backend.

priorpose imports this module through the entry point
``[project.entry-points.priorpose] geometric = "priorpose_geometric.plugin"`` and calls every
function marked with ``priorpose.plugin.hookimpl`` whose name is a hook of
:mod:`priorpose.plugin.spec`.
"""

from __future__ import annotations

from priorpose.plugin import BuildContext, Registry, config_factory, hookimpl

from priorpose_geometric.backend import GeometricBackend, GeometricConfig

__all__ = ["build_geometric_backend", "priorpose_register_backends"]


def _build(context: BuildContext, config: GeometricConfig) -> GeometricBackend:
    return GeometricBackend(context.priors, config, seed=context.seed)


#: ``build_geometric_backend(context, **fields of GeometricConfig)``. ``config_factory`` gives
#: it a signature listing the config's fields with their defaults, so the registry rejects
#: unknown keys with a ``ConfigError`` naming the valid ones, and the defaults live only in
#: :class:`GeometricConfig`.
build_geometric_backend = config_factory(GeometricConfig, _build, name="build_geometric_backend")


@hookimpl
def priorpose_register_backends(registry: Registry) -> None:
    """Add the ``geometric`` backend to priorpose's backend registry."""
    registry.register(
        "geometric", build_geometric_backend,
        description="training-free: scaled ICP of the category prior (classical baseline)",
    )
