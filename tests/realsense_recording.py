"""Writing a small RealSense recording without a camera (librealsense's software device)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _intrinsics(rs, w: int, h: int, f: float):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy = w, h, f, f
    i.ppx, i.ppy = (w - 1) / 2, (h - 1) / 2
    i.model, i.coeffs = rs.distortion.none, [0.0] * 5
    return i


def _stream(rs, kind, fmt, bpp: int, uid: int, w: int, h: int, f: float):
    v = rs.video_stream()
    v.type, v.index, v.uid, v.width, v.height, v.fps = kind, 0, uid, w, h, 30
    v.bpp, v.fmt, v.intrinsics = bpp, fmt, _intrinsics(rs, w, h, f)
    return v


def write_recording(stem: Path, colors: list[np.ndarray], depths: list[np.ndarray],
                    depth_units: float = 1e-3, color_format: str = "rgb8",
                    color_f: float = 50.0, depth_f: float = 25.0,
                    with_color: bool = True, skip_color: frozenset[int] = frozenset()) -> Path:
    """Record ``colors`` ``(H, W, 3)`` uint8 (in the byte order of ``color_format``) and
    ``depths`` ``(h, w)`` uint16 (units of ``depth_units`` m) as frames 1, 2, ... at 30 fps,
    the two cameras at one place (identity extrinsics) looking the same way.

    Colour frames whose index is in ``skip_color`` are not recorded (a stream with holes).

    Returns the file: ``stem.bag`` where librealsense records ROS1 bags, else ``stem.db3``
    (librealsense >= 2.56 records rosbag2 files only).
    """
    import pyrealsense2 as rs

    dev = rs.software_device()
    ds = dev.add_sensor("Depth")
    h, w = depths[0].shape
    dp = ds.add_video_stream(_stream(rs, rs.stream.depth, rs.format.z16, 2, 0, w, h, depth_f),
                             True)
    ds.add_read_only_option(rs.option.depth_units, depth_units)
    sensors = [(ds, dp, depths, 2)]
    if with_color:
        cs = dev.add_sensor("Color")
        H, W = colors[0].shape[:2]
        cp = cs.add_video_stream(_stream(rs, rs.stream.color, getattr(rs.format, color_format),
                                         3, 1, W, H, color_f), True)
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        dp.register_extrinsics_to(cp, ext)
        sensors.append((cs, cp, colors, 3))
    path = stem.with_suffix(".bag")
    try:
        rec = rs.recorder(str(path), dev)
    except RuntimeError:  # "Output file must have .db3 extension"
        path = stem.with_suffix(".db3")
        rec = rs.recorder(str(path), dev)
    for sensor, prof, _, _ in sensors:
        sensor.open(prof)
        sensor.start(lambda f: None)
    for k in range(len(depths)):
        for sensor, prof, arrays, bpp in sensors:
            if arrays is colors and k in skip_color:
                continue
            a = np.ascontiguousarray(arrays[k])
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = a, a.shape[1] * bpp, bpp
            f.timestamp, f.frame_number = (k + 1) * 1000 / 30, k + 1
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
    for sensor, _, _, _ in sensors:
        sensor.stop()
        sensor.close()
    del rec  # the file is complete once the recorder is gone
    return path
