"""A restricted unpickler for dataset files: numpy arrays and builtin containers only.

The NOCS benchmark ships labels, model point sets and detection results as pickles. Loading
an untrusted pickle with :func:`pickle.load` can run arbitrary code, so :func:`load` admits
only the globals that numpy arrays, dtypes and scalars need to be rebuilt (for numpy 1.x
``numpy.core`` and 2.x ``numpy._core`` module names) plus a few harmless builtins. Anything else
raises :class:`~priorpose.errors.UnsafePickleError` before the global is imported.

    >>> import numpy as np, tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "x.pkl")
    >>> dump({"a": np.arange(3)}, path)
    >>> load(path)["a"].tolist()
    [0, 1, 2]
"""

from __future__ import annotations

import io
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

from priorpose.core.files import make_readable
from priorpose.errors import DatasetError, UnsafePickleError

__all__ = ["load", "loads", "dump", "ALLOWED_GLOBALS"]

_NUMPY_CORE = ("numpy.core", "numpy._core")

#: ``(module, name)`` pairs the unpickler may resolve.
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    [(f"{core}.multiarray", "_reconstruct") for core in _NUMPY_CORE]
    + [(f"{core}.multiarray", "scalar") for core in _NUMPY_CORE]
    + [(f"{core}.numeric", "_frombuffer") for core in _NUMPY_CORE]
    + [
        ("numpy", "dtype"),
        ("numpy", "ndarray"),
        # protocol 0-2 pickles store bytes as latin-1 text re-encoded by this function
        ("_codecs", "encode"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "complex"),
        ("builtins", "bytearray"),
        ("builtins", "slice"),
        ("builtins", "range"),
    ]
)


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str):
        # latin1 lets numpy arrays pickled by Python 2 load (numpy's documented choice)
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        mod = "builtins" if module == "__builtin__" else module
        if (mod, name) not in ALLOWED_GLOBALS:
            raise UnsafePickleError(
                f"{self._source}: refused to load global '{module}.{name}'; only numpy arrays, "
                "dtypes, scalars and builtin containers are allowed"
            )
        return super().find_class(mod, name)


def loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the restrictions of :func:`load`; ``source`` names it in errors."""
    try:
        return _RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except Exception as e:  # truncated or garbled streams raise many different types
        raise DatasetError(f"{source}: not a readable pickle ({type(e).__name__}: {e})") from e


def load(path: str | Path) -> Any:
    """Read a pickle that may only hold numpy arrays/scalars and builtin containers.

    Raises:
        DatasetError: the file is missing or not a valid pickle.
        UnsafePickleError: the pickle references any other global (nothing is executed).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"cannot read pickle {path}: {e}") from e
    return loads(data, source=str(path))


def dump(obj: Any, path: str | Path) -> None:
    """Pickle ``obj`` to ``path`` atomically (a temp file in the same folder, then rename),
    with the usual permissions (:func:`~priorpose.core.files.make_readable`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(obj, f, protocol=4)
        make_readable(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
