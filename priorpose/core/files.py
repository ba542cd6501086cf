"""File helpers shared by the writers of datasets, priors and checkpoints."""

from __future__ import annotations

import os

__all__ = ["make_readable"]


def make_readable(path: str | os.PathLike[str]) -> None:
    """Give a temporary file the usual permissions (``0666`` minus the umask).

    ``tempfile.mkstemp`` creates files readable by their owner only (``0600``); a dataset,
    prior or checkpoint renamed from one would stay unreadable to the other users of a shared
    folder.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
