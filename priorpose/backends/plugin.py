"""Built-in plugin: registers the neural backends (PriorPose and its ablation variants)."""

from __future__ import annotations

from priorpose.plugin.registry import Registry
from priorpose.plugin.spec import hookimpl


@hookimpl
def priorpose_register_backends(registry: Registry) -> None:
    from priorpose.backends.neural import register_neural_backends

    register_neural_backends(registry)
