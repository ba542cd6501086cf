"""The exception hierarchy of priorpose.

Every error the library raises on purpose derives from :class:`PriorPoseError`, so callers can
catch one type. Messages say what was wrong and list the valid choices where there are any.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "PriorPoseError",
    "InvalidInputError",
    "ShapeError",
    "UnknownNameError",
    "UnknownBackendError",
    "UnknownCategoryError",
    "ConfigError",
    "CheckpointError",
    "PluginError",
    "DatasetError",
    "UnsafePickleError",
    "FrameSourceError",
    "TrackingError",
]


class PriorPoseError(Exception):
    """Root of every error raised by priorpose."""


class InvalidInputError(PriorPoseError, ValueError):
    """An argument has the wrong type, range, units or content."""


class ShapeError(InvalidInputError):
    """An array argument does not have the documented shape."""


class UnknownNameError(PriorPoseError, KeyError):
    """A name (backend, category, preset, ...) is not one of the available choices."""

    def __init__(self, kind: str, name: object, choices: Iterable[str]):
        self.kind = kind
        self.name = name
        self.choices = sorted(choices)
        super().__init__(f"{kind} {name!r} does not exist. Available: {self.choices}")

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0])


class UnknownBackendError(UnknownNameError):
    """The configured backend (or segmenter, classifier, refiner) is not registered."""


class UnknownCategoryError(UnknownNameError):
    """A category has no prior (or is not known to the model)."""


class ConfigError(PriorPoseError, ValueError):
    """A configuration is malformed: unknown keys, wrong types, missing values."""


class CheckpointError(PriorPoseError):
    """A checkpoint is missing, corrupt, or does not match the configured architecture."""


class PluginError(PriorPoseError):
    """A plugin failed to import or to register its components."""


class DatasetError(PriorPoseError):
    """A dataset file is missing, corrupt, or not in the expected format."""


class UnsafePickleError(DatasetError):
    """A pickle file holds objects other than numpy arrays and builtin containers."""


class FrameSourceError(InvalidInputError):
    """A frame source (a folder of colour/depth images, a sensor recording) is missing, empty,
    unpaired or unreadable."""


class TrackingError(InvalidInputError):
    """A frame that does not fit a :class:`~priorpose.tracking.PoseTracker`'s tracks (another
    camera: call ``reset()`` first)."""
