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

from typing import Any

from priorpose.errors import InvalidInputError, ShapeError

__all__ = ["check_shape", "check_finite"]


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
