"""Built-in plugin: registers the segmenters."""

from __future__ import annotations

from priorpose.plugin.registry import Registry
from priorpose.plugin.spec import hookimpl


@hookimpl
def priorpose_register_segmenters(registry: Registry) -> None:
    from priorpose.segment.tabletop import TabletopSegmenter

    registry.register(
        "tabletop",
        TabletopSegmenter.from_context,
        description="Open3D RANSAC table-plane removal + DBSCAN clustering (class-agnostic)",
    )
