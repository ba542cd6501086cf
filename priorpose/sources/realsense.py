"""Intel RealSense recordings (``.bag``, ``.db3``): :class:`RealSenseRecording`.

Needs ``pyrealsense2`` (``pip install 'priorpose[realsense]'``; wheels exist for Linux x86-64
and Windows x86-64). librealsense plays the recording without real-time pacing (no frame is
dropped however slow the consumer), its synchroniser pairs the depth and colour frames, and
``rs.align`` registers the depth to the colour camera. Each frame then has:

- colour: the colour stream's pixels as RGB (``rgb8``, ``bgr8``, ``rgba8`` and ``bgra8``
  streams are read);
- depth: the aligned ``z16`` depth times the depth sensor's depth scale (m per unit, recorded
  with the file; 0.001 on most RealSense cameras), 0 where missing;
- intrinsics: the colour stream's (the depth is aligned to it), as a pinhole camera: a
  distortion model with non-zero coefficients is ignored, with a warning;
- timestamp: the frameset's timestamp as recorded (ms in the device's clock domain) / 1000.

librealsense 2.56 and later record rosbag2 ``.db3`` files (``rs.recorder`` refuses other
names); they read ROS1 ``.bag`` files (the RealSense Viewer's and older librealsense
recordings) too. Observed with librealsense 2.59: the synchroniser does not deliver the first
frameset of a ROS1 ``.bag`` recorded by 2.55, which 2.55 itself delivers.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import RGBDFrame
from priorpose.errors import FrameSourceError, PriorPoseError
from priorpose.sources.base import FrameSource, TimedFrame

__all__ = ["RealSenseRecording", "RECORDING_SUFFIXES", "COLOR_FORMATS"]

#: File name extensions of RealSense recordings: ROS1 bag and rosbag2 (SQLite) files.
RECORDING_SUFFIXES = (".bag", ".db3")

#: Colour stream formats read, and the channel order that makes them RGB.
COLOR_FORMATS: dict[str, tuple[int, int, int]] = {
    "rgb8": (0, 1, 2), "bgr8": (2, 1, 0), "rgba8": (0, 1, 2), "bgra8": (2, 1, 0),
}

# Seconds without a frameset while the playback still runs before the recording counts as stalled.
_STALL_S = 10.0


def import_pyrealsense2() -> Any:
    """The ``pyrealsense2`` module, or a :class:`FrameSourceError` saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise FrameSourceError(
            "reading RealSense recordings needs pyrealsense2: pip install 'priorpose[realsense]'"
            " (wheels exist for Linux x86-64 and Windows x86-64; elsewhere build librealsense "
            f"with its Python bindings) ({e})") from None
    return rs


class RealSenseRecording(FrameSource):
    """The depth and colour frames of a RealSense recording, depth aligned to colour.

    Args:
        path: a ``.bag`` or ``.db3`` file.

    Attributes:
        intrinsics: the colour stream's camera.
        depth_scale: metres per depth unit, as recorded.
        color_format: the colour stream's format (one of :data:`COLOR_FORMATS`).

    Raises:
        FrameSourceError: pyrealsense2 is not installed, the file does not exist or is not a
            recording librealsense can read, or it lacks a ``z16`` depth stream or a colour
            stream in a readable format (the message lists the streams it has).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.name = str(self.path)
        if not self.path.is_file():
            raise FrameSourceError(f"recording {self.path} does not exist")
        rs = import_pyrealsense2()
        try:
            device = rs.context().load_device(str(self.path))
        except RuntimeError as e:
            raise FrameSourceError(f"cannot read {self.path} as a RealSense recording: {e}"
                                   ) from None
        depth = color = None
        streams: list[str] = []
        depth_scale = None
        for sensor in device.query_sensors():
            for prof in sensor.get_stream_profiles():
                kind, fmt = prof.stream_type(), prof.format()
                streams.append(f"{kind.name}/{fmt.name}")
                if kind == rs.stream.depth and fmt == rs.format.z16 and depth is None:
                    depth = prof
                    if sensor.is_depth_sensor():
                        depth_scale = float(sensor.as_depth_sensor().get_depth_scale())
                elif kind == rs.stream.color and color is None:
                    color = prof
        if depth is None or color is None:
            raise FrameSourceError(
                f"{self.path} needs a z16 depth stream and a colour stream; it has {streams}")
        if color.format().name not in COLOR_FORMATS:
            raise FrameSourceError(
                f"{self.path}: colour stream format {color.format().name!r} is not read. "
                f"Readable: {list(COLOR_FORMATS)} (record the colour stream as rgb8 or bgr8)")
        if not depth_scale or not depth_scale > 0:
            raise FrameSourceError(f"{self.path}: the recording has no depth scale")
        self.depth_scale = depth_scale
        self.color_format = color.format().name
        #: the most a frameset's colour and depth timestamps may differ (ms): half the slower
        #: stream's frame period
        self.max_skew_ms = 500.0 / min(int(depth.fps()) or 30, int(color.fps()) or 30)
        ci = color.as_video_stream_profile().get_intrinsics()
        try:
            self.intrinsics = CameraIntrinsics(ci.fx, ci.fy, ci.ppx, ci.ppy, ci.width, ci.height)
        except PriorPoseError as e:
            raise FrameSourceError(f"{self.path}: colour stream intrinsics: {e}") from None
        if any(abs(c) > 0 for c in ci.coeffs):
            warnings.warn(
                f"{self.path}: the colour stream has a {ci.model.name} distortion with "
                f"coefficients {list(ci.coeffs)}; priorpose uses a pinhole camera and ignores "
                "them", RuntimeWarning, stacklevel=2)
        self._order = COLOR_FORMATS[self.color_format]
        del device

    def __iter__(self) -> Iterator[TimedFrame]:
        rs = import_pyrealsense2()
        pipe, cfg = rs.pipeline(), rs.config()
        cfg.enable_device_from_file(str(self.path), repeat_playback=False)
        cfg.enable_stream(rs.stream.depth)
        cfg.enable_stream(rs.stream.color)
        try:
            # non-real-time playback set before the start: set after it, frames race past
            resolved = cfg.resolve(rs.pipeline_wrapper(pipe))
            resolved.get_device().as_playback().set_real_time(False)
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise FrameSourceError(f"cannot play {self.path}: {e}") from None
        playback = profile.get_device().as_playback()
        align = rs.align(rs.stream.color)
        name = self.path.name
        index, last = 0, time.monotonic()
        try:
            while True:
                ok, frames = pipe.try_wait_for_frames(200)
                if not ok:
                    if playback.current_status() == rs.playback_status.stopped:
                        return
                    if time.monotonic() - last > _STALL_S:
                        raise FrameSourceError(f"{self.path}: no frame for {_STALL_S:.0f} s "
                                               "while the playback runs")
                    continue
                last = time.monotonic()
                yield self._frame(align, frames, index, name)
                index += 1
        finally:
            pipe.stop()

    def _frame(self, align: Any, frames: Any, index: int, name: str) -> TimedFrame:
        t = float(frames.get_timestamp()) / 1000.0
        c0, d0 = frames.get_color_frame(), frames.get_depth_frame()
        skew = abs(c0.get_timestamp() - d0.get_timestamp()) if c0 and d0 else 0.0
        if skew > self.max_skew_ms:
            # librealsense's synchroniser can pair a held-back frame with a later one of the
            # other stream (seen on a loaded machine): not one moment, so not one RGB-D frame
            return TimedFrame(index, t, "device", _files(name, c0, d0), error=FrameSourceError(
                f"{self.path} frameset {index}: colour #{c0.get_frame_number()} and depth "
                f"#{d0.get_frame_number()} are {skew:.1f} ms apart (more than "
                f"{self.max_skew_ms:.1f} ms, half a frame): skipped"))
        try:
            aligned = align.process(frames)
            d, c = aligned.get_depth_frame(), aligned.get_color_frame()
        except RuntimeError as e:
            return TimedFrame(index, t, "device", (name,), error=FrameSourceError(
                f"{self.path} frameset {index}: alignment failed: {e}"))
        files = _files(name, c, d)
        if not (d and c):
            missing = "depth" if not d else "colour"
            return TimedFrame(index, t, "device", files or (name,), error=FrameSourceError(
                f"{self.path} frameset {index} has no {missing} frame"))
        color = np.asanyarray(c.get_data())[..., list(self._order)]
        depth = np.asanyarray(d.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        try:
            frame = RGBDFrame(np.ascontiguousarray(color), depth, self.intrinsics)
        except PriorPoseError as e:
            return TimedFrame(index, t, "device", files, error=e)
        return TimedFrame(index, t, "device", files, frame=frame)


def _files(name: str, color: Any, depth: Any) -> tuple[str, ...]:
    """``TimedFrame.files`` of a frameset: ``rec.bag:color#<n>``, ``rec.bag:depth#<m>`` for
    the frames it has."""
    return tuple(f"{name}:{kind}#{f.get_frame_number()}"
                 for kind, f in (("color", color), ("depth", depth)) if f)
