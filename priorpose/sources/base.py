"""The frame-source interface: an iterable of timestamped RGB-D frames.

A source yields one :class:`TimedFrame` per frame, in order. A frame that cannot be read (a
missing partner file, a corrupt image, a size mismatch) is yielded too, with ``frame=None``
and the typed error, so that one bad frame never ends the stream; errors that concern the
whole source (a missing folder, no frames at all, an unreadable recording) are raised when the
source is opened.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import RGBDFrame
from priorpose.errors import FrameSourceError, PriorPoseError

__all__ = ["TimedFrame", "FrameSource", "TIMESTAMP_SOURCES", "open_frames"]

#: Where a :attr:`TimedFrame.timestamp` comes from: ``"name"`` (the file name is a time in
#: seconds), ``"fps"`` (frame index / the source's frame rate), ``"device"`` (the sensor's
#: own frame timestamp, as recorded).
TIMESTAMP_SOURCES = ("name", "fps", "device")


@dataclass(frozen=True, eq=False)
class TimedFrame:
    """One frame of a :class:`FrameSource`.

    Attributes:
        index: the frame's position in the source (0, 1, ...); unreadable frames count.
        timestamp: seconds; its origin is ``timestamp_source`` (one of
            :data:`TIMESTAMP_SOURCES`): for ``"fps"`` the first frame is at 0, for ``"name"``
            and ``"device"`` it is the time the file or the sensor gives.
        timestamp_source: see :data:`TIMESTAMP_SOURCES`.
        files: what the frame was read from: the colour and depth file names, or
            ``"<recording>:color#<n>"`` and ``"<recording>:depth#<n>"`` with the sensor's
            frame numbers.
        frame: the frame; None when it could not be read.
        error: why the frame could not be read (None when ``frame`` is set).
    """

    index: int
    timestamp: float
    timestamp_source: str
    files: tuple[str, ...]
    frame: RGBDFrame | None = None
    error: PriorPoseError | None = None

    def __post_init__(self) -> None:
        if (self.frame is None) == (self.error is None):
            raise FrameSourceError("a TimedFrame holds either a frame or an error")
        if self.timestamp_source not in TIMESTAMP_SOURCES:
            raise FrameSourceError(f"timestamp_source {self.timestamp_source!r} is not valid. "
                                   f"Valid: {list(TIMESTAMP_SOURCES)}")

    @property
    def ok(self) -> bool:
        """True when the frame was read."""
        return self.frame is not None

    def require(self) -> RGBDFrame:
        """The frame, or the error that kept it from being read (raised)."""
        if self.frame is None:
            assert self.error is not None
            raise self.error
        return self.frame


class FrameSource(ABC):
    """An iterable of :class:`TimedFrame` from one camera.

    Attributes:
        intrinsics: the camera of every frame (depth registered to the colour camera).
        name: what the source reads (the folder or the recording), for messages and records.
    """

    intrinsics: CameraIntrinsics
    name: str

    @abstractmethod
    def __iter__(self) -> Iterator[TimedFrame]:
        """The frames, in order; iterating again starts from the first frame."""

    def __len__(self) -> int:
        """The number of frames, where the source knows it before reading them."""
        raise TypeError(f"{type(self).__name__} does not know its length before reading")


def open_frames(
    path: str | Path,
    intrinsics: CameraIntrinsics | str | Path | None = None,
    depth_scale: float | None = None,
    fps: float = 30.0,
) -> FrameSource:
    """The frame source of ``path``: a RealSense recording or a folder of image pairs.

    Args:
        path: a ``.bag`` / ``.db3`` recording (:class:`~priorpose.sources.RealSenseRecording`)
            or a folder (:class:`~priorpose.sources.ImageSequence`).
        intrinsics: folders only: the camera, a JSON file (priorpose's or Open3D's layout,
            :meth:`CameraIntrinsics.load`) or ``"camera25"`` / ``"real275"``; None reads
            ``intrinsics.json`` in the folder. A recording carries its own.
        depth_scale: folders only: depth file units per metre (None: 1000 for integer images,
            1 for float images).
        fps: folders only: the frame rate of file names that are not timestamps.

    Raises:
        FrameSourceError: the path does not exist, or is a file of another kind, or the
            recording options are given for a folder and vice versa.
    """
    p = Path(path)
    if p.is_file():
        from priorpose.sources.realsense import RECORDING_SUFFIXES, RealSenseRecording

        if p.suffix.lower() not in RECORDING_SUFFIXES:
            raise FrameSourceError(
                f"{p} is a file but not a RealSense recording ({', '.join(RECORDING_SUFFIXES)}"
                "); for a folder of colour/depth images pass the folder")
        if intrinsics is not None or depth_scale is not None:
            raise FrameSourceError(
                f"{p} is a recording: it carries its own intrinsics and depth scale; do not "
                "pass intrinsics or a depth scale for it")
        return RealSenseRecording(p)
    if p.is_dir():
        from priorpose.sources.folder import ImageSequence

        return ImageSequence(p, intrinsics, depth_scale=depth_scale, fps=fps)
    raise FrameSourceError(f"frame source {p} does not exist (expected a folder of colour/"
                           "depth images or a RealSense .bag/.db3 recording)")
