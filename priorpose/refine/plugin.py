"""Built-in plugin: registers the ``icp`` refiner."""

from __future__ import annotations

from priorpose.plugin.registry import Registry, config_factory
from priorpose.plugin.spec import hookimpl
from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig

#: ``build_icp_refiner(context, **fields of IcpRefinerConfig)``: the registered factory; its
#: parameters and defaults are those of :class:`IcpRefinerConfig`.
build_icp_refiner = config_factory(IcpRefinerConfig, lambda context, cfg: IcpRefiner(cfg),
                                   name="build_icp_refiner")


@hookimpl
def priorpose_register_refiners(registry: Registry) -> None:
    registry.register(
        "icp", build_icp_refiner,
        description="Open3D ICP (point-to-plane + scaled point-to-point), kept only if it helps",
    )
