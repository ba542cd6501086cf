"""Where a benchmark's numbers come from: the machine, the checkout and the versions, written
beside the results (``priorpose bench robustness``, ``priorpose bench tracking``)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

__all__ = ["machine_info", "git_state", "versions", "provenance"]


def machine_info() -> dict[str, Any]:
    """The machine: ``platform``, ``cpu_model`` (``/proc/cpuinfo``'s model name, None where
    there is none), ``cores`` (``os.cpu_count()``) and ``cores_usable`` (the affinity)."""
    cpu = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_model": cpu, "cores": os.cpu_count(), "cores_usable": usable}


def git_state() -> dict[str, Any]:
    """The checkout's commit and whether it has uncommitted changes (None outside git)."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], check=True, capture_output=True,
                               text=True, timeout=10).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def versions() -> dict[str, str | None]:
    from importlib import metadata

    out: dict[str, str | None] = {}
    for pkg in ("priorpose", "torch", "numpy", "open3d"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out



def provenance() -> dict[str, Any]:
    """``{"machine", "git", "versions"}`` (:func:`machine_info`, :func:`git_state`,
    :func:`versions`)."""
    return {"machine": machine_info(), "git": git_state(), "versions": versions()}
