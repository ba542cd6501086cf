"""Built-in plugin: registers the image encoders of the neural backends."""

from __future__ import annotations

from priorpose.plugin.registry import Registry
from priorpose.plugin.spec import hookimpl


@hookimpl
def priorpose_register_image_encoders(registry: Registry) -> None:
    from priorpose.models.image_encoders import register_builtin_image_encoders

    register_builtin_image_encoders(registry)
