"""Frame sources: timestamped RGB-D frames from a folder of images or a sensor recording.

    >>> from priorpose.sources import open_frames              # doctest: +SKIP
    >>> for item in open_frames("capture/", intrinsics="intrinsics.json"):  # doctest: +SKIP
    ...     if item.ok:
    ...         poses = estimator.predict(item.frame)

See ``docs/streams.md``.
"""

from priorpose.sources.base import TIMESTAMP_SOURCES, FrameSource, TimedFrame, open_frames
from priorpose.sources.folder import IMAGE_SUFFIXES, ImageSequence
from priorpose.sources.realsense import COLOR_FORMATS, RECORDING_SUFFIXES, RealSenseRecording

__all__ = [
    "FrameSource",
    "TimedFrame",
    "TIMESTAMP_SOURCES",
    "open_frames",
    "ImageSequence",
    "IMAGE_SUFFIXES",
    "RealSenseRecording",
    "RECORDING_SUFFIXES",
    "COLOR_FORMATS",
]
