"""Wall-clock timing of a callable, shared by the benchmarks (``priorpose bench``), the
ablation's latency rows and the runtime comparison (:mod:`priorpose.deploy`).

    >>> mean_seconds(lambda: None, repeats=3) >= 0.0
    True
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["mean_seconds"]


def mean_seconds(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """Mean wall time (s) of ``repeats`` calls of ``fn()`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats
