"""The one YAML reader of configuration files and ``--set KEY=VALUE`` values.

PyYAML follows YAML 1.1, where a float needs a dot: ``3e-4`` and ``-1e9`` are read as the
strings ``'3e-4'`` and ``'-1e9'``, and a config field checked as a number then refuses them.
Every config file and override in priorpose goes through :func:`load_yaml`, whose loader also
reads an exponent without a dot as a float (as YAML 1.2 and JSON do).

>>> load_yaml("lr: 3e-4\\nsteps: 10\\nname: 1e")
{'lr': 0.0003, 'steps': 10, 'name': '1e'}
>>> parse_value("-1e9"), parse_value("[0.08, 2e-2]"), parse_value("")
(-1000000000.0, [0.08, 0.02], '')
>>> parse_assignment("refine.workers=2", "--set")
('refine.workers', 2)
"""

from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["load_yaml", "parse_value", "parse_assignment"]


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also resolves ``1e-3``-style scalars (no dot) to floats."""


# an exponent form YAML 1.1's float pattern misses (it needs a dot); ints and dotted floats
# match the loader's own resolvers first, so only these reach this one
_EXP_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT, list("-+0123456789"))


def load_yaml(text: str) -> Any:
    """Parse YAML ``text`` (a config file's) with exponent floats; raises ``yaml.YAMLError``."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def parse_value(raw: str) -> Any:
    """One ``--set KEY=VALUE`` value: YAML (``false``, ``[a, b]``, ``3e-4``); empty -> ``''``."""
    return load_yaml(raw) if raw.strip() else ""


def parse_assignment(item: str, flag: str, form: str = "key=value") -> tuple[str, Any]:
    """One ``KEY=VALUE`` override -> ``(key, value)`` (key stripped, value by
    :func:`parse_value`); raises ``ConfigError`` naming ``flag`` for a missing ``=``, an empty
    key or a value that is not YAML (``form``: how the message spells a valid item)."""
    from priorpose.errors import ConfigError

    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"{flag} {item!r} must look like {form}")
    try:
        return key.strip(), parse_value(raw)
    except yaml.YAMLError as e:
        raise ConfigError(f"{flag} {item!r}: value is not valid YAML ({e})") from None
