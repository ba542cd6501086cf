"""Declarative shape and value checks for array arguments.

``check_shape(x, "N 3", name="points")`` validates a numpy array or torch tensor against a
space-separated pattern, and optionally its kind of dtype (``dtype="float"``, ``"int"``,
``"bool"``). Symbols bind across calls that share a ``dims`` dict, so the same ``N`` must
agree between arguments, whether they are arrays or tensors::

    >>> import numpy as np
    >>> import torch
    >>> dims = {}
    >>> check_shape(np.zeros((5, 3)), "N 3", name="points", dims=dims)
    >>> check_shape(torch.zeros(5, dtype=torch.int64), "N", name="ids", dims=dims, dtype="int")
    >>> dims["N"]
    5
    >>> check_shape(torch.zeros(4), "N", name="scores", dims=dims)
    Traceback (most recent call last):
    ...
    priorpose.errors.ShapeError: scores must have shape (N) with N=5, got (4,)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from priorpose.errors import InvalidInputError, ShapeError

__all__ = ["check_shape", "check_finite", "check_known_keys", "coerce_scalar",
           "dataclass_from_dict"]

T = TypeVar("T")


#: the dtype kinds :func:`check_shape` tells apart (numpy's ``dtype.kind`` letters of each)
_DTYPE_KINDS = {"float": "fc", "int": "iu", "bool": "b"}


def _dtype_kind(x: Any) -> str:
    """``"float"``, ``"int"``, ``"bool"`` or ``"other"`` for a numpy array or torch tensor."""
    dtype = x.dtype
    if hasattr(dtype, "is_floating_point"):  # a torch dtype (no ``kind``; torch not imported)
        if dtype.is_floating_point or dtype.is_complex:
            return "float"
        return "bool" if str(dtype) == "torch.bool" else "int"
    kind = getattr(dtype, "kind", "")
    return next((k for k, letters in _DTYPE_KINDS.items() if kind and kind in letters), "other")


def check_shape(x: Any, pattern: str, *, name: str, dims: dict[str, int] | None = None,
                dtype: str | None = None) -> None:
    """Raise :class:`ShapeError` unless ``x.shape`` matches ``pattern`` (and, with ``dtype``,
    :class:`InvalidInputError` unless its dtype is of that kind).

    Args:
        x: a numpy array or torch tensor (sizes are read as Python ints, so this also runs
            while a network is traced or exported with fixed shapes).
        pattern: space-separated dimensions; integers are exact, ``*`` matches one dimension of
            any size, other tokens are symbols bound on first use.
        name: the argument's name, used in the message.
        dims: symbol bindings shared between checks (updated in place).
        dtype: None (any), ``"float"`` (floating point of any width), ``"int"`` (signed or
            unsigned integers) or ``"bool"``.
    """
    shape = getattr(x, "shape", None)
    if shape is None:
        raise ShapeError(f"{name} must be an array with shape ({pattern}), got {type(x).__name__}")
    if dtype is not None:
        if dtype not in _DTYPE_KINDS:
            raise InvalidInputError(f"dtype kind {dtype!r} is not valid. Valid: "
                                    f"{list(_DTYPE_KINDS)}")
        if _dtype_kind(x) != dtype:
            raise InvalidInputError(f"{name} must have {'an' if dtype == 'int' else 'a'} "
                                    f"{dtype} dtype, got {x.dtype}")
    tokens = pattern.split()
    if len(shape) != len(tokens):
        raise ShapeError(f"{name} must have shape ({pattern}), got {tuple(shape)}")
    bound = dims if dims is not None else {}
    for size, tok in zip(shape, tokens):
        if tok == "*":
            continue
        if tok.isdigit():
            if int(tok) != size:
                raise ShapeError(f"{name} must have shape ({pattern}), got {tuple(shape)}")
            continue
        if tok in bound and bound[tok] != size:
            raise ShapeError(
                f"{name} must have shape ({pattern}) with {tok}={bound[tok]}, got {tuple(shape)}"
            )
        bound[tok] = int(size)


def check_finite(x: Any, *, name: str) -> None:
    """Raise :class:`InvalidInputError` if ``x`` has NaN or infinite entries."""
    import numpy as np

    if not np.all(np.isfinite(np.asarray(x))):
        raise InvalidInputError(f"{name} must be finite (no NaN or inf)")


def check_known_keys(given: Iterable[str], valid: Iterable[str], *, where: str,
                     prefix: str = "") -> None:
    """Raise :class:`ConfigError` naming the unknown keys of ``given`` and the valid ones.

    ``prefix`` (e.g. ``"train."``) is put before the unknown keys in the message.

    >>> check_known_keys({"lr": 1}, ["lr", "steps"], where="train config")
    """
    from priorpose.errors import ConfigError

    valid = list(valid)
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise ConfigError(f"unknown key(s) {[prefix + k for k in unknown]} in {where}. "
                          f"Valid: {valid}")


def dataclass_from_dict(cls: type[T], d: Mapping[str, Any], *, where: str | None = None,
                        prefix: str = "",
                        convert: Callable[[str, Any], Any] | None = None) -> T:
    """Build the config dataclass ``cls`` from a plain mapping (YAML, JSON, a checkpoint).

    The one way every config dataclass is read: the keys must be ``cls``'s fields (an unknown
    key raises :class:`~priorpose.errors.ConfigError` naming it and listing the valid keys in
    declaration order), each scalar is checked against its field's type
    (:func:`coerce_scalar`), and a value the constructor refuses (its ``__post_init__``
    checks, a missing required field) becomes a ``ConfigError`` too.

    Args:
        cls: a dataclass.
        d: the mapping.
        where: the config's name in messages (default: ``prefix`` or the class name).
        prefix: the section (``"train"``): keys are named ``train.lr`` in messages.
        convert: ``convert(key, value)`` applied after the scalar check, e.g. lists to the
            tuples a frozen dataclass stores.

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Opt:
    ...     lr: float = 1e-3
    ...     steps: int = 10
    >>> dataclass_from_dict(Opt, {"lr": "3e-4"})
    Opt(lr=0.0003, steps=10)
    >>> dataclass_from_dict(Opt, {"lrr": 1}, prefix="train")
    Traceback (most recent call last):
    ...
    priorpose.errors.ConfigError: unknown key(s) ['train.lrr'] in train. Valid: ['lr', 'steps']
    """
    from priorpose.errors import ConfigError

    name = where or prefix or cls.__name__
    if not isinstance(d, Mapping):
        raise ConfigError(f"config {name!r} must be a mapping, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    dot = f"{prefix}." if prefix else ""
    check_known_keys(d, list(fields), where=name, prefix=dot)
    kwargs = {}
    for k, v in d.items():
        t = fields[k].type  # a string under ``from __future__ import annotations``
        v = coerce_scalar(dot + k, t if isinstance(t, str) else getattr(t, "__name__", str(t)), v)
        kwargs[k] = convert(k, v) if convert is not None else v
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"invalid {name} config: {e}") from None


def coerce_scalar(key: str, type_name: str, value: Any) -> Any:
    """Check/convert a scalar to its field's annotated type ``type_name`` (``"float"``,
    ``"int | None"``, ...): YAML reads ``3e-4`` as a string, ``1`` for a float field as an
    int; a bool or str field refuses other types. Other annotations pass the value through.

    >>> coerce_scalar("train.lr", "float", "3e-4"), coerce_scalar("steps", "int", 2.0)
    (0.0003, 2)
    """
    from priorpose.errors import ConfigError

    base = type_name.replace(" | None", "").strip()
    if value is None and "None" in type_name:
        return None
    try:
        if base == "float" and not isinstance(value, bool):
            return float(value)
        if base == "int" and not isinstance(value, bool) and float(value) == int(float(value)):
            return int(float(value))
    except (TypeError, ValueError):
        pass
    else:
        if base not in ("float", "int"):
            if base == "bool" and not isinstance(value, bool):
                raise ConfigError(f"{key} must be true or false, got {value!r}")
            if base == "str" and not isinstance(value, str):
                raise ConfigError(f"{key} must be a string, got {value!r}")
            if base.startswith("list") and not isinstance(value, list):
                raise ConfigError(f"{key} must be a list, got {value!r}")
            return value
    raise ConfigError(f"{key} must be {'a number' if base == 'float' else 'an integer'}, "
                      f"got {value!r}")
