"""The plugin system: hookspecs, registries and the manager that fills them."""

from priorpose.plugin.manager import (
    Components,
    PluginFailure,
    build_components,
    get_components,
    reset_components,
)
from priorpose.plugin.registry import BuildContext, ComponentEntry, Registry, config_factory
from priorpose.plugin.spec import hookimpl, hookspec

__all__ = [
    "BuildContext",
    "ComponentEntry",
    "Components",
    "PluginFailure",
    "Registry",
    "build_components",
    "config_factory",
    "get_components",
    "hookimpl",
    "hookspec",
    "reset_components",
]
