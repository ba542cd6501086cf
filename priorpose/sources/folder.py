"""A folder of colour/depth image pairs with one camera: :class:`ImageSequence`.

Pairing rule (the first layout that matches):

1. ``color/`` and ``depth/`` subfolders: ``color/<name>.<ext>`` pairs with
   ``depth/<name>.<ext2>`` of the same ``<name>`` (Open3D's and most capture tools' layout).
2. Files in the folder itself: ``<name>_color.<ext>`` pairs with ``<name>_depth.<ext2>`` (the
   NOCS layout, ``0000_color.png`` / ``0000_depth.png``; other ``<name>_*`` files such as
   ``_mask.png`` are ignored).

Extensions: ``.png``, ``.jpg``, ``.jpeg`` (colour), ``.tif``, ``.tiff`` (float depth in m).
Frames are ordered by ``<name>`` in natural order (``frame2`` before ``frame10``). Timestamps:
when every ``<name>`` is a decimal number with a fraction (``1305031102.175304``), it is the
time in seconds; otherwise frame ``i`` is at ``i / fps``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.frame import RGBDFrame
from priorpose.errors import FrameSourceError, PriorPoseError
from priorpose.sources.base import FrameSource, TimedFrame

__all__ = ["ImageSequence", "IMAGE_SUFFIXES"]

#: File name extensions of colour and depth images (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")

_TIME_NAME = re.compile(r"^\d+\.\d+$")


def _natural_key(name: str) -> list:
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t]


def _by_name(files: list[Path], strip: str, where: Path) -> dict[str, Path]:
    """``name -> file`` for image files, ``strip`` removed from the stem's end; duplicates
    (``0001.png`` and ``0001.jpg``) are refused."""
    out: dict[str, Path] = {}
    for f in sorted(files):
        if f.suffix.lower() not in IMAGE_SUFFIXES or not f.is_file():
            continue
        stem = f.stem
        if strip:
            if not stem.endswith(strip):
                continue
            stem = stem[: -len(strip)]
        if stem in out:
            raise FrameSourceError(
                f"{where}: two images for frame {stem!r} ({out[stem].name}, {f.name}); keep one")
        out[stem] = f
    return out


class ImageSequence(FrameSource):
    """Colour/depth image pairs in a folder, one camera (see the module for the pairing rule).

    Args:
        folder: the folder.
        intrinsics: the camera (a value, a JSON file in priorpose's or Open3D's layout, or a
            preset name); None reads ``folder/intrinsics.json``.
        depth_scale: depth file units per metre; None: 1000 for integer images (uint16 mm),
            1 for float images (m), as :meth:`RGBDFrame.from_files`.
        fps: frame rate for the timestamps of names that are not times.

    Raises:
        FrameSourceError: the folder does not exist, holds no colour/depth pair in either
            layout (the message says what was looked for and what was found), has only one of
            ``color/`` and ``depth/``, two images for one frame, or no intrinsics.

    Frames whose partner is missing, whose images cannot be read or differ in size are
    yielded with their error (:class:`TimedFrame`), in their place in the order.
    """

    def __init__(self, folder: str | Path, intrinsics: CameraIntrinsics | str | Path | None = None,
                 depth_scale: float | None = None, fps: float = 30.0):
        self.folder = Path(folder)
        self.name = str(self.folder)
        if not self.folder.is_dir():
            raise FrameSourceError(f"frame folder {self.folder} does not exist")
        if not fps > 0:
            raise FrameSourceError(f"fps must be positive, got {fps}")
        if depth_scale is not None and not depth_scale > 0:
            raise FrameSourceError(f"depth_scale must be positive, got {depth_scale}")
        self.depth_scale, self.fps = depth_scale, float(fps)
        self.layout, colors, depths = self._discover()
        names = sorted(set(colors) | set(depths), key=_natural_key)
        self._pairs = [(n, colors.get(n), depths.get(n)) for n in names]
        self.timestamps_from_names = all(_TIME_NAME.match(n) for n in names)
        if intrinsics is None:
            path = self.folder / "intrinsics.json"
            if not path.is_file():
                raise FrameSourceError(
                    f"no intrinsics for {self.folder}: pass them (a JSON file in priorpose's "
                    "or Open3D's layout, or camera25/real275) or put intrinsics.json in the "
                    "folder")
            intrinsics = path
        try:
            self.intrinsics = CameraIntrinsics.from_spec(intrinsics)
        except PriorPoseError as e:
            raise FrameSourceError(str(e)) from None

    def _discover(self) -> tuple[str, dict[str, Path], dict[str, Path]]:
        cdir, ddir = self.folder / "color", self.folder / "depth"
        if cdir.is_dir() or ddir.is_dir():
            if not (cdir.is_dir() and ddir.is_dir()):
                have, lack = ("color", "depth") if cdir.is_dir() else ("depth", "color")
                raise FrameSourceError(f"{self.folder} has a {have}/ folder but no {lack}/ "
                                       "folder: both are needed (same file names in each)")
            colors = _by_name(list(cdir.iterdir()), "", cdir)
            depths = _by_name(list(ddir.iterdir()), "", ddir)
            layout = "color/ + depth/"
        else:
            files = list(self.folder.iterdir())
            colors = _by_name(files, "_color", self.folder)
            depths = _by_name(files, "_depth", self.folder)
            layout = "<name>_color + <name>_depth"
        if not set(colors) & set(depths):
            images = sorted(p.name for p in self.folder.rglob("*")
                            if p.suffix.lower() in IMAGE_SUFFIXES)[:4]
            raise FrameSourceError(
                f"no colour/depth pairs in {self.folder} (layout {layout!r}: {len(colors)} "
                f"colour, {len(depths)} depth images, none with the same name). Expected "
                "color/<name>.png + depth/<name>.png, or <name>_color.png + <name>_depth.png"
                + (f"; found e.g. {images}" if images else "; found no images"))
        return layout, colors, depths

    def __len__(self) -> int:
        return len(self._pairs)

    def _timestamp(self, index: int, name: str) -> tuple[float, str]:
        if self.timestamps_from_names:
            return float(name), "name"
        return index / self.fps, "fps"

    def __iter__(self) -> Iterator[TimedFrame]:
        for i, (name, color, depth) in enumerate(self._pairs):
            t, src = self._timestamp(i, name)
            files = tuple(str(p) for p in (color, depth) if p is not None)
            if color is None or depth is None:
                have, lack = ("depth", "colour") if color is None else ("colour", "depth")
                err = FrameSourceError(
                    f"frame {name!r}: {have} image {files[0]} has no {lack} image of the same "
                    f"name (layout {self.layout})")
                yield TimedFrame(i, t, src, files, error=err)
                continue
            try:
                frame = RGBDFrame.from_files(color, depth, self.intrinsics, self.depth_scale)
            except PriorPoseError as e:
                yield TimedFrame(i, t, src, files, error=e)
                continue
            yield TimedFrame(i, t, src, files, frame=frame)
