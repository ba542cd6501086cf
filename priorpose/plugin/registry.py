"""Named component registries filled by plugin hooks."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from priorpose.core.prior import CategoryPrior
from priorpose.errors import ConfigError, UnknownBackendError

__all__ = ["BuildContext", "ComponentEntry", "Registry"]


@dataclass(frozen=True)
class BuildContext:
    """What a component factory may need besides its own parameters.

    Attributes:
        priors: category name -> prior, the categories this estimator knows.
        checkpoint: a weights file for learned components, or None.
        device: torch device string (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
        seed: seed for any sampling a component does.
        n_points: observed points per object given to backends.
        crop_size: side of the square image crop given to backends (pixels).
    """

    priors: Mapping[str, CategoryPrior] = field(default_factory=dict)
    checkpoint: Path | None = None
    device: str = "cpu"
    seed: int = 0
    n_points: int = 1024
    crop_size: int = 224


@dataclass(frozen=True)
class ComponentEntry:
    """One registered component: its name, factory, description and the plugin that gave it."""

    name: str
    factory: Callable[..., Any]
    description: str = ""
    plugin: str = ""

    def parameters(self) -> list[str]:
        """Keyword parameters the factory accepts (besides ``context``)."""
        sig = inspect.signature(self.factory)
        return [p for p in list(sig.parameters)[1:] if sig.parameters[p].kind in
                (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)]


class Registry:
    """Components of one kind (``"backend"``, ``"segmenter"``, ...), by name."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, ComponentEntry] = {}
        self._current_plugin = ""

    def register(self, name: str, factory: Callable[..., Any], *, description: str = "") -> None:
        """Add a component. ``factory(context: BuildContext, **params)`` builds it.

        Raises:
            ConfigError: the name is taken by another plugin.
        """
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{self.kind} names must be non-empty strings, got {name!r}")
        if name in self._entries:
            other = self._entries[name].plugin
            raise ConfigError(f"{self.kind} {name!r} is already registered by plugin {other!r}")
        self._entries[name] = ComponentEntry(name, factory, description, self._current_plugin)

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self):
        return iter(self._entries[n] for n in self.names())

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, name: str) -> ComponentEntry:
        try:
            return self._entries[name]
        except KeyError:
            raise UnknownBackendError(self.kind, name, self._entries) from None

    def build(self, name: str, params: Mapping[str, Any] | None, context: BuildContext) -> Any:
        """Build component ``name`` with keyword ``params``.

        Raises:
            UnknownBackendError: no such component (the message lists the registered ones).
            ConfigError: a parameter is not accepted by the factory (the valid ones are listed).
        """
        entry = self.get(name)
        params = dict(params or {})
        sig = inspect.signature(entry.factory)
        accepts_kwargs = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
        if not accepts_kwargs:
            unknown = sorted(set(params) - set(entry.parameters()))
            if unknown:
                raise ConfigError(
                    f"unknown parameter(s) {unknown} for {self.kind} {name!r}. "
                    f"Valid: {entry.parameters()}"
                )
        return entry.factory(context, **params)
