"""Built-in plugin: registers the ``icp`` and ``align`` refiners."""

from __future__ import annotations

from priorpose.plugin.registry import Registry, config_factory
from priorpose.plugin.spec import hookimpl
from priorpose.refine.align import AlignConfig, AlignRefiner
from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig

#: ``build_icp_refiner(context, **fields of IcpRefinerConfig)``: the registered factory; its
#: parameters and defaults are those of :class:`IcpRefinerConfig`.
build_icp_refiner = config_factory(IcpRefinerConfig, lambda context, cfg: IcpRefiner(cfg),
                                   name="build_icp_refiner")

#: ``build_align_refiner(context, **fields of AlignConfig)``; seeded by ``context.seed``.
build_align_refiner = config_factory(
    AlignConfig, lambda context, cfg: AlignRefiner(cfg, seed=getattr(context, "seed", 0)),
    name="build_align_refiner")


@hookimpl
def priorpose_register_refiners(registry: Registry) -> None:
    registry.register(
        "icp", build_icp_refiner,
        description="Open3D ICP (point-to-plane + scaled point-to-point), kept only if it helps",
    )
    registry.register(
        "align", build_align_refiner,
        description="coarse to fine: a shape-alignment search around the backend's pose, "
                    "width from its uncertainty, kept only where it scores higher",
    )
