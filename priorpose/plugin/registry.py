"""Named component registries filled by plugin hooks."""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from priorpose.core.prior import CategoryPrior
from priorpose.errors import ConfigError, PluginError, PriorPoseError, UnknownBackendError
from priorpose.observation import ObservationSpec

__all__ = ["BuildContext", "ComponentEntry", "Registry", "config_factory"]


@dataclass(frozen=True)
class BuildContext:
    """What a component factory may need besides its own parameters.

    Attributes:
        priors: category name -> prior, the categories this estimator knows.
        checkpoint: a weights file for learned components, or None.
        device: torch device string (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
        seed: seed for any sampling a component does.
        observation: the estimator config's observation (a backend with an
            ``observation_spec`` of its own is fed that instead).
        model: the name of the configured model (:mod:`priorpose.models.registry`), or None.
    """

    priors: Mapping[str, CategoryPrior] = field(default_factory=dict)
    checkpoint: Path | None = None
    device: str = "cpu"
    seed: int = 0
    observation: ObservationSpec = field(default_factory=ObservationSpec)
    model: str | None = None

    @property
    def n_points(self) -> int:
        """``observation.n_points``."""
        return self.observation.n_points

    @property
    def crop_size(self) -> int:
        """``observation.crop_size``."""
        return self.observation.crop_size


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
            PluginError: the factory raised something else (its exception is the cause).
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
        try:
            return entry.factory(context, **params)
        except PriorPoseError:
            raise
        except Exception as e:  # a plugin's own bug: name it, keep the cause
            raise PluginError(f"{self.kind} {name!r} failed to build: {type(e).__name__}: "
                              f"{e}") from e


def config_factory(config_cls: type, build: Callable[[BuildContext, Any], Any],
                   name: str | None = None) -> Callable[..., Any]:
    """A factory ``(context, **fields)`` for components configured by a dataclass.

    The factory's signature lists the fields of ``config_cls`` with their defaults, so the
    registry rejects unknown parameters and lists the valid ones, and the defaults live in one
    place (the dataclass). Lists given for tuple-valued fields (YAML has no tuples) become
    tuples. ``build(context, config)`` makes the component.
    """
    fields = dataclasses.fields(config_cls)
    tuple_fields = {f.name for f in fields if isinstance(f.default, tuple)}

    def factory(context: BuildContext, **params: Any) -> Any:
        params = {k: tuple(v) if k in tuple_fields and isinstance(v, list) else v
                  for k, v in params.items()}
        return build(context, config_cls(**params))

    def default(f: dataclasses.Field) -> Any:
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        return inspect.Parameter.empty

    P = inspect.Parameter
    factory.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
        [P("context", P.POSITIONAL_OR_KEYWORD)]
        + [P(f.name, P.KEYWORD_ONLY, default=default(f)) for f in fields])
    factory.__name__ = name or f"build_from_{config_cls.__name__}"
    factory.__doc__ = f"Build from a :class:`{config_cls.__name__}` (keyword per field)."
    return factory
