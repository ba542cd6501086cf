"""Declarative shape and value checks for array arguments.

``check_shape(x, "N 3", name="points")`` validates a numpy array or torch tensor against a
space-separated pattern. Symbols bind across calls that share a ``dims`` dict, so the same
``N`` must agree between arguments::

    >>> import numpy as np
    >>> dims = {}
    >>> check_shape(np.zeros((5, 3)), "N 3", name="points", dims=dims)
    >>> check_shape(np.zeros((5,)), "N", name="scores", dims=dims)
    >>> dims["N"]
    5
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from priorpose.errors import InvalidInputError, ShapeError

__all__ = ["check_shape", "check_finite", "check_known_keys"]


def check_shape(x: Any, pattern: str, *, name: str, dims: dict[str, int] | None = None) -> None:
    """Raise :class:`ShapeError` unless ``x.shape`` matches ``pattern``.

    Args:
        x: a numpy array or torch tensor.
        pattern: space-separated dimensions; integers are exact, ``*`` matches one dimension of
            any size, other tokens are symbols bound on first use.
        name: the argument's name, used in the message.
        dims: symbol bindings shared between checks (updated in place).
    """
    shape = getattr(x, "shape", None)
    if shape is None:
        raise ShapeError(f"{name} must be an array with shape ({pattern}), got {type(x).__name__}")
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
