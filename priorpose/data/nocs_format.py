"""Read and write the public NOCS dataset layout (CAMERA25, REAL275) and synthetic look-alikes.

Layout (as released by NOCS and completed by the SPD preprocessing)::

    ROOT/CAMERA/{train,val}/XXXXX/XXXX_{color,depth,mask,coord}.png, XXXX_meta.txt[, _label.pkl]
    ROOT/Real/{train,test}/scene_K/XXXX_...
    ROOT/camera_full_depths/{train,val}/XXXXX/XXXX_composed.png   (CAMERA depth with background)
    ROOT/obj_models/{camera_train,camera_val,real_train,real_test}.pkl  (model id -> (P, 3))
    results/mrcnn_results/{val,real_test}/results_{val,test}_{folder}_{XXXX}.pkl  (optional)

Per frame:

- ``color.png``: RGB.
- ``depth.png``: uint16 millimetres, or a 3-channel encoding ``G * 256 + R`` (as OpenCV reads it,
  BGR channels 1 and 2) where 32001 marks missing depth.
- ``mask.png``: instance ids, 255 background; the red channel (BGR channel 2) when 3-channel.
- ``coord.png``: NOCS map, RGB / 255 with z flipped (``1 - z``), minus 0.5; black background.
- ``meta.txt``: ``inst_id cls_id model_id`` (REAL) or ``inst_id cls_id synset model_id``
  (CAMERA); class 0 is a distractor.
- ``label.pkl`` (SPD): ``class_ids, bboxes (y1, x1, y2, x2), scales, rotations, translations,
  instance_ids, model_list`` and, for test sets, ``size`` (NOCS-unit extents), ``poses`` (sRT),
  ``handle_visibility``.

Class ids: 1..6 are the NOCS categories (:data:`~priorpose.core.NOCS_CATEGORIES` order), unless
a ``categories.json`` (``{"categories": [name, ...]}``, class id ``k + 1`` is ``name[k]``) lies
next to or above the frames: the class table of a dataset of other categories (``priorpose
synth --meshes`` writes one). :attr:`FrameRef.categories` is the table a frame uses.

Convention: ``p_cam = scale * R @ p_nocs + t`` with ``scale`` the label's NOCS-to-metre factor;
metric size ``= scale * size_nocs``. For synthetic data ``scale = ||size||`` exactly; for the
real models (box diagonal about, not exactly, 1) the two differ by under a percent.

Without a label file (the official release before ``priorpose prepare nocs``,
:mod:`priorpose.data.nocs_prepare`, or SPD's preprocessing) the objects come from ``meta.txt``
and the mask only, with ``rotation`` etc. None, unless ``read_frame(...,
fit_missing_poses=True)`` estimates them on the fly by the NOCS alignment of the coord map to
the depth (without SPD's rejection rules and mug re-centring, which ``prepare nocs`` applies).

Every pickle is read with :mod:`priorpose.data.safe_pickle`.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from priorpose.core.camera import CameraIntrinsics
from priorpose.core.detection import Detection
from priorpose.core.files import make_readable
from priorpose.core.frame import RGBDFrame, decode_encoded_depth
from priorpose.core.images import as_rgb, read_image
from priorpose.core.prior import NOCS_CATEGORIES
from priorpose.data import safe_pickle
from priorpose.errors import DatasetError, PriorPoseError

__all__ = [
    "FrameRef",
    "NocsObject",
    "NocsFrame",
    "ScanReport",
    "list_frames",
    "read_frame",
    "write_frame",
    "scan",
    "decode_depth",
    "decode_nocs_map",
    "encode_nocs_map",
    "CATEGORIES_FILE",
    "read_categories",
    "write_categories",
    "dataset_categories",
]

#: The class table file of a dataset whose categories are not the NOCS ones.
CATEGORIES_FILE = "categories.json"

_BACKGROUND = 255
_SUFFIXES = ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt")


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives.

    Attributes:
        prefix: path without the ``_color.png`` etc. suffix, e.g. ``ROOT/Real/test/scene_1/0000``.
        subset: the frame's folder relative to the root minus the scene folder, e.g.
            ``"Real/test"``, ``"CAMERA/val"`` or ``"test"`` for a synthetic split.
        intrinsics: the camera of the subset.
        depth_path: the depth image to read (``camera_full_depths`` composed depth for CAMERA
            when present, else ``_depth.png``).
        results_path: a precomputed segmentation result pickle, if one was found.
        categories: the class table: class id ``k + 1`` is ``categories[k]`` (the NOCS
            categories unless a ``categories.json`` says otherwise).
    """

    prefix: Path
    subset: str
    intrinsics: CameraIntrinsics
    depth_path: Path
    results_path: Path | None = None
    categories: tuple[str, ...] = NOCS_CATEGORIES

    @property
    def name(self) -> str:
        """``folder/XXXX``: unique within a subset."""
        return f"{self.prefix.parent.name}/{self.prefix.name}"

    def path(self, suffix: str) -> Path:
        return self.prefix.parent / f"{self.prefix.name}_{suffix}"


@dataclass(frozen=True, eq=False)
class NocsObject:
    """One annotated instance of a frame (the reader's ``GroundTruthObject``).

    Pose fields are None for distractors and for objects of unlabeled frames.

    Attributes:
        instance_id: the value of the instance in ``instance_mask``.
        class_id: class id (1..K) in the frame's class table (:attr:`FrameRef.categories`),
            0 for a distractor.
        category: category name, None for a distractor.
        rotation: ``(3, 3)`` NOCS to camera.
        translation: ``(3,)`` m, camera frame.
        scale: NOCS-to-metre factor (``||size||`` for synthetic data).
        size: ``(3,)`` metric tight-box extents (m) = scale * NOCS extents.
        handle_visible: for mugs, whether the handle is visible (True when not annotated).
        model_id: the instance's model name.
        is_distractor: a non-category object (class 0).
        model_points: ``(P, 3)`` canonical model points (NOCS) when the models file is found.
        bbox: ``(4,)`` ``(y1, x1, y2, x2)`` (x2, y2 exclusive) as in the labels, if known.
        pose_source: ``"label"``, ``"coord_fit"`` or ``"none"``.
    """

    instance_id: int
    class_id: int
    category: str | None
    rotation: np.ndarray | None
    translation: np.ndarray | None
    scale: float | None
    size: np.ndarray | None
    handle_visible: bool
    model_id: str
    is_distractor: bool
    model_points: np.ndarray | None = None
    bbox: np.ndarray | None = None
    pose_source: str = "label"

    @property
    def has_pose(self) -> bool:
        return self.rotation is not None and self.size is not None


@dataclass(frozen=True, eq=False)
class NocsFrame:
    """A read frame.

    Attributes:
        ref: where it came from.
        frame: colour, metric depth and intrinsics.
        instance_mask: ``(H, W)`` uint8, 255 background, else instance id.
        nocs_map: ``(H, W, 3)`` float32 NOCS coordinates, NaN off-object; None without coord.png.
        objects: annotated instances (distractors included, flagged ``is_distractor``).
        detections: precomputed segmentation results, or None where none were found.
    """

    ref: FrameRef
    frame: RGBDFrame
    instance_mask: np.ndarray
    nocs_map: np.ndarray | None
    objects: list[NocsObject]
    detections: list[Detection] | None = None

    @property
    def labeled_objects(self) -> list[NocsObject]:
        """Non-distractor objects with a pose."""
        return [o for o in self.objects if not o.is_distractor and o.has_pose]

    def object_mask(self, obj: NocsObject) -> np.ndarray:
        """``(H, W)`` bool mask of one object."""
        return self.instance_mask == obj.instance_id


@dataclass
class ScanReport:
    """What :func:`scan` found.

    Attributes:
        n_frames: frames listed.
        n_frames_usable: frames with at least one usable object.
        n_objects: non-distractor objects annotated in ``meta.txt``.
        n_objects_usable: objects with a pose and at least ``min_points`` valid depth pixels.
        per_category: usable objects per category.
        skipped: reason -> count (frames and objects).
        examples: reason -> up to 5 example frame names (or error messages).
    """

    n_frames: int = 0
    n_frames_usable: int = 0
    n_objects: int = 0
    n_objects_usable: int = 0
    per_category: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    examples: dict[str, list[str]] = field(default_factory=dict)

    def _skip(self, reason: str, example: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1
        ex = self.examples.setdefault(reason, [])
        if len(ex) < 5:
            ex.append(example)

    def summary(self) -> str:
        lines = [
            f"frames: {self.n_frames_usable}/{self.n_frames} usable",
            f"objects: {self.n_objects_usable}/{self.n_objects} usable",
            "per category: " + ", ".join(f"{k} {v}" for k, v in sorted(self.per_category.items())),
        ]
        for k, v in self.skipped.items():
            lines.append(f"skipped ({k}): {v}, e.g. {self.examples[k][:2]}")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- decoding


def decode_depth(img: np.ndarray, source: str = "depth") -> np.ndarray:
    """``(H, W)`` uint16 millimetres from a depth image as PIL reads it.

    A 3-channel image (RGB order) is the NOCS encoding ``G * 256 + R``, i.e. the OpenCV
    ``d[:, :, 1] * 256 + d[:, :, 2]`` of BGR, with 32001 meaning missing (returned as 0).
    """
    if img.ndim == 3 and img.shape[2] >= 3:
        return decode_encoded_depth(img)
    if img.ndim == 2 and img.dtype in (np.uint16, np.int32, np.uint32, np.int64):
        if img.size and (img.min() < 0 or img.max() > 65535):
            raise DatasetError(f"{source}: depth values outside uint16 range")
        return img.astype(np.uint16)
    raise DatasetError(
        f"{source}: expected a uint16 depth image (mm) or a 3-channel encoded one, got "
        f"shape {img.shape} dtype {img.dtype}"
    )


def decode_nocs_map(img: np.ndarray, instance_mask: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float32 NOCS from an RGB ``coord.png`` array; NaN where the mask is 255."""
    c = img[..., :3].astype(np.float32) / 255.0
    c[..., 2] = 1.0 - c[..., 2]
    c -= 0.5
    c[instance_mask == _BACKGROUND] = np.nan
    return c


def encode_nocs_map(nocs: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB ``coord.png`` content from NOCS coordinates (NaN -> black)."""
    c = np.array(nocs, dtype=np.float64) + 0.5
    c[..., 2] = 1.0 - c[..., 2]
    c = np.where(np.isfinite(c), c, 0.0)
    return np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)


def _open_image(path: Path, what: str) -> np.ndarray:
    return read_image(path, what, error=DatasetError)


def _read_mask(path: Path) -> np.ndarray:
    m = _open_image(path, "instance mask PNG (ids, 255 background)")
    if m.ndim == 3:
        m = m[..., 0]  # red = BGR channel 2
    if m.dtype != np.uint8:
        if m.max() > 255:
            raise DatasetError(f"{path}: instance ids must fit in uint8, got max {m.max()}")
        m = m.astype(np.uint8)
    return np.ascontiguousarray(m)


def _read_meta(path: Path) -> list[tuple[int, int, str]]:
    if not path.is_file():
        raise DatasetError(
            f"missing file {path}: expected 'inst_id cls_id [synset] model_id' lines"
        )
    rows = []
    for k, line in enumerate(path.read_text().splitlines()):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (3, 4):
            raise DatasetError(
                f"{path} line {k + 1}: expected 'inst_id cls_id model_id' (REAL) or "
                f"'inst_id cls_id synset model_id' (CAMERA), got {line!r}"
            )
        try:
            rows.append((int(parts[0]), int(parts[1]), parts[-1]))
        except ValueError as e:
            raise DatasetError(f"{path} line {k + 1}: ids must be integers, got {line!r}") from e
    return rows


# ----------------------------------------------------------------------------- discovery


def _guess_intrinsics(frame_dir: Path, root: Path) -> CameraIntrinsics | None:
    d = frame_dir
    for _ in range(6):
        f = d / "intrinsics.json"
        if f.is_file():
            return CameraIntrinsics.load(f)
        if d == root.parent or d.parent == d:
            break
        d = d.parent
    for part in reversed(frame_dir.resolve().parts):
        p = part.lower()
        if p in ("camera", "camera25", "camera_full_depths"):
            return CameraIntrinsics.camera25()
        if p in ("real", "real275"):
            return CameraIntrinsics.real275()
    return None


def read_categories(path: str | Path) -> tuple[str, ...]:
    """The class table in a ``categories.json`` file (class id ``k + 1`` is entry ``k``).

    Raises:
        DatasetError: the file is unreadable or not ``{"categories": [unique names]}``.
    """
    import json

    try:
        d = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read the class table {path}: {e}") from None
    cats = d.get("categories") if isinstance(d, dict) else None
    if (not isinstance(cats, list) or not cats or not all(isinstance(c, str) for c in cats)
            or len(set(cats)) != len(cats)):
        raise DatasetError(f"{path} must hold {{\"categories\": [name, ...]}} with unique "
                           f"names (class id k + 1 = name k), got {d!r}")
    try:
        return _checked_categories(cats)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def _checked_categories(categories) -> tuple[str, ...]:
    cats = tuple(categories)
    bad = [c for c in cats if not c or c != c.strip() or any(ch.isspace() for ch in c)]
    if bad or not cats or len(set(cats)) != len(cats) or "distractor" in cats:
        raise DatasetError(f"category names must be unique, non-empty, without spaces and not "
                           f"'distractor'; got {list(cats)}")
    if len(cats) > 254:
        raise DatasetError(f"at most 254 categories fit the class ids, got {len(cats)}")
    return cats


def write_categories(out_dir: str | Path, categories) -> Path | None:
    """Write ``out_dir/categories.json`` for a class table other than the NOCS one (whose
    datasets need none); returns its path, or None for the NOCS table."""
    import json

    cats = _checked_categories(categories)
    if cats == NOCS_CATEGORIES:
        return None
    path = Path(out_dir) / CATEGORIES_FILE
    if path.is_file() and read_categories(path) == cats:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic(path, lambda tmp: Path(tmp).write_text(json.dumps({"categories": list(cats)},
                                                              indent=2) + "\n"))
    return path


def _guess_categories(frame_dir: Path, root: Path) -> tuple[str, ...]:
    d = frame_dir
    for _ in range(6):
        f = d / CATEGORIES_FILE
        if f.is_file():
            return read_categories(f)
        if d == root.parent or d.parent == d:
            break
        d = d.parent
    return NOCS_CATEGORIES


def dataset_categories(refs: Iterable[FrameRef]) -> tuple[str, ...]:
    """The one class table of ``refs`` (NOCS for none).

    Raises:
        DatasetError: the frames use different class tables.
    """
    tables = {r.categories for r in refs}
    if len(tables) > 1:
        raise DatasetError(f"the frames use different class tables: {sorted(tables)}; "
                           "evaluate or train on one dataset (one categories.json) at a time")
    return next(iter(tables), NOCS_CATEGORIES)


def _find_up(start: Path, name: str, levels: int = 5) -> Path | None:
    d = start
    for _ in range(levels):
        if (d / name).exists():
            return d / name
        if d.parent == d:
            return None
        d = d.parent
    return None


def _composed_depth(prefix: Path) -> Path | None:
    """``camera_full_depths/{split}/{folder}/{XXXX}_composed.png`` for a CAMERA frame."""
    parts = prefix.parts
    for i in range(len(parts) - 3, -1, -1):
        if parts[i].lower() == "camera":
            split, folder = parts[i + 1], parts[-2]
            base = Path(*parts[:i])
            p = base / "camera_full_depths" / split / folder / f"{prefix.name}_composed.png"
            return p if p.is_file() else None
    return None


def _results_index(results_dir: Path | None) -> dict[str, Path]:
    """``"{folder}_{XXXX}"`` -> the SPD-style ``results_*_{folder}_{XXXX}.pkl`` in
    ``results_dir`` (the first in sorted order), read once per listing (one directory scan
    instead of a glob per frame)."""
    if results_dir is None:
        return {}
    if not results_dir.is_dir():
        raise DatasetError(f"results folder {results_dir} is not a folder")
    index: dict[str, Path] = {}
    for f in sorted(results_dir.glob("results_*.pkl")):
        parts = f.stem.split("_")  # results, <split words...>, scene, folder-id, XXXX
        for k in range(2, len(parts) - 1):  # every "{folder}_{XXXX}" tail the name can end in
            index.setdefault("_".join(parts[k:]), f)
    return index


def list_frames(
    root: str | Path,
    subset: str | None = None,
    intrinsics: CameraIntrinsics | None = None,
    results_dir: str | Path | None = None,
    prefer_composed_depth: bool = True,
) -> list[FrameRef]:
    """All frames (``*_color.png`` with a ``_meta.txt``) under ``root``, sorted.

    Args:
        root: the dataset root (``data``), a subset folder, or a synthetic output folder.
        subset: keep frames whose subset starts with this (case-insensitive), e.g.
            ``"Real/test"``, ``"CAMERA"``, ``"train"``.
        intrinsics: the camera; by default from an ``intrinsics.json`` next to or above the
            frames, else CAMERA25/REAL275 by the folder name (``CAMERA``/``Real``).
        results_dir: folder of SPD-style ``results_*_{folder}_{XXXX}.pkl`` segmentation
            results (e.g. ``results/mrcnn_results/real_test``).
        prefer_composed_depth: for CAMERA frames read ``camera_full_depths``'s composed depth
            where present.

    Raises:
        DatasetError: ``root`` is not a folder, or the camera of some frames is unknown.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset root {root} is not a folder")
    results = _results_index(Path(results_dir) if results_dir is not None else None)
    refs: list[FrameRef] = []
    cam_cache: dict[Path, CameraIntrinsics | None] = {}
    cat_cache: dict[Path, tuple[str, ...]] = {}
    for color in sorted(root.rglob("*_color.png")):
        if "camera_full_depths" in color.parts:
            continue
        prefix = color.parent / color.name[: -len("_color.png")]
        rel = color.parent.relative_to(root).parts
        sub = "/".join(rel[:-1]) if len(rel) > 1 else (rel[0] if rel else ".")
        if subset is not None and not sub.lower().startswith(subset.strip("/").lower()):
            continue
        if not (color.parent / f"{prefix.name}_meta.txt").is_file():
            continue
        if intrinsics is not None:
            cam = intrinsics
        else:
            if color.parent not in cam_cache:
                cam_cache[color.parent] = _guess_intrinsics(color.parent, root)
            cam = cam_cache[color.parent]
            if cam is None:
                raise DatasetError(
                    f"unknown camera for {prefix}: put an intrinsics.json next to the frames, "
                    "name the folders CAMERA/Real, or pass intrinsics="
                )
        depth = (_composed_depth(prefix) if prefer_composed_depth else None) or prefix.parent / (
            f"{prefix.name}_depth.png"
        )
        if color.parent not in cat_cache:
            cat_cache[color.parent] = _guess_categories(color.parent, root)
        refs.append(FrameRef(prefix, sub, cam, depth,
                             results.get(f"{prefix.parent.name}_{prefix.name}"),
                             cat_cache[color.parent]))
    return refs


# ----------------------------------------------------------------------------- models


@functools.lru_cache(maxsize=16)
def _load_models_pkl(path: str) -> dict[str, np.ndarray]:
    d = safe_pickle.load(path)
    if not isinstance(d, dict):
        raise DatasetError(
            f"{path}: expected a dict model_id -> (P, 3) points, got {type(d).__name__}"
        )
    return d


def _models_dir(prefix: Path) -> Path | None:
    return _find_up(prefix.parent, "obj_models", levels=6)


def _model_points(prefix: Path, subset: str, model_id: str) -> np.ndarray | None:
    mdir = _models_dir(prefix)
    if mdir is None or not mdir.is_dir():
        return None
    single = mdir / "points" / f"{model_id}.npy"
    if single.is_file():
        return np.load(single, allow_pickle=False).astype(np.float32)
    parts = [p.lower() for p in subset.split("/")]
    preferred = []
    # the CAMERA/Real folder and split on the frame's path: camera_val.pkl, real_test.pkl
    # (also when a dataset root is the subset folder itself, e.g. data/NOCS/CAMERA/train)
    path_parts = [q.lower() for q in prefix.parts]
    for i in range(len(path_parts) - 3, -1, -1):
        if path_parts[i] in ("camera", "real"):
            preferred.append(mdir / f"{path_parts[i]}_{path_parts[i + 1]}.pkl")
            break
    if len(parts) >= 2:
        preferred.append(mdir / f"{parts[-2]}_{parts[-1]}.pkl")
    preferred.append(mdir / f"{parts[-1]}.pkl")  # synthetic: test.pkl
    candidates = [p for p in preferred if p.is_file()]
    if not candidates:
        candidates = [p for p in sorted(mdir.glob("*.pkl")) if p.name != "mug_meta.pkl"]
    for p in candidates:
        models = _load_models_pkl(str(p))
        if model_id in models:
            return np.asarray(models[model_id], dtype=np.float32)
    return None


# ----------------------------------------------------------------------------- reading


def _arr(label: dict[str, Any], key: str, n: int, shape: tuple[int, ...], path: Path) -> np.ndarray:
    a = np.asarray(label[key], dtype=np.float64)
    if a.shape != (n, *shape):
        raise DatasetError(f"{path}: '{key}' must have shape {(n, *shape)}, got {a.shape}")
    return a


def _read_label(path: Path) -> dict[str, Any]:
    label = safe_pickle.load(path)
    if not isinstance(label, dict):
        raise DatasetError(f"{path}: expected a dict of label arrays, got {type(label).__name__}")
    need = {"class_ids", "instance_ids", "scales", "rotations", "translations", "model_list"}
    missing = need - set(label)
    if missing:
        raise DatasetError(f"{path}: label lacks keys {sorted(missing)}; has {sorted(label)}")
    return label


def _read_detections(path: Path, shape: tuple[int, int],
                     categories: tuple[str, ...] = NOCS_CATEGORIES) -> list[Detection]:
    r = safe_pickle.load(path)
    if not isinstance(r, dict):
        raise DatasetError(f"{path}: expected a dict of segmentation results")

    def pick(*keys: str) -> Any:
        for k in keys:
            if k in r:
                return r[k]
        raise DatasetError(f"{path}: segmentation results lack any of {list(keys)}")

    cls = np.asarray(pick("pred_class_ids", "class_ids")).astype(int).reshape(-1)
    scores = np.asarray(pick("pred_scores", "scores"), dtype=np.float64).reshape(-1)
    masks = np.asarray(pick("pred_masks", "masks"))
    n = len(cls)
    if masks.ndim == 2 and n == 1:
        masks = masks[..., None]
    if n and (masks.ndim != 3 or masks.shape[:2] != shape or masks.shape[2] != n):
        raise DatasetError(
            f"{path}: masks must be (H, W, {n}) with (H, W)={shape}, got {masks.shape}"
        )
    dets = []
    for i in range(n):
        c = int(cls[i])
        cat = categories[c - 1] if 1 <= c <= len(categories) else None
        dets.append(Detection(masks[..., i].astype(bool), cat, float(np.clip(scores[i], 0, 1))))
    return dets


def _fit_pose(nocs: np.ndarray, depth: np.ndarray, mask: np.ndarray, cam: CameraIntrinsics,
              seed: int = 0):
    """The NOCS alignment of one instance (RANSAC similarity of its coord map to its depth
    points, :func:`~priorpose.geometry.similarity.ransac_umeyama`), or None."""
    from priorpose.geometry.similarity import ransac_umeyama

    valid = mask & np.isfinite(depth) & (depth > 0) & np.all(np.isfinite(nocs), -1)
    vs, us = np.nonzero(valid)
    if vs.size < 16:
        return None
    pts = cam.backproject(us, vs, depth[vs, us])
    fit = ransac_umeyama(nocs[vs, us].astype(np.float64), pts, np.random.default_rng(seed))
    if fit is None:
        return None
    return fit.transform.R, fit.transform.t, float(fit.transform.s)


def read_frame(
    ref: FrameRef, with_models: bool = True, fit_missing_poses: bool = False,
    with_coord: bool = True,
) -> NocsFrame:
    """Read one frame.

    Args:
        ref: from :func:`list_frames`.
        with_models: attach each object's canonical model points when an ``obj_models``
            folder with its model is found. Whatever its value, a label without ``size`` /
            ``sizes`` (SPD's train labels) gets the NOCS size from the model's extents.
        fit_missing_poses: for frames without ``_label.pkl``, estimate each object's pose by
            the NOCS alignment (RANSAC over Umeyama) of its coord-map NOCS to its depth
            points; ``priorpose prepare nocs`` writes the labels with all of SPD's rules.
        with_coord: decode ``coord.png`` into ``nocs_map`` (about a third of the read time;
            training computes NOCS labels from the poses and turns it off). Implied by
            ``fit_missing_poses``.

    Raises:
        DatasetError: a file is missing, unreadable or inconsistent (the message names it).
    """
    color = as_rgb(_open_image(ref.path("color.png"), "RGB colour image")).astype(np.uint8,
                                                                                   copy=False)
    depth_img = _open_image(ref.depth_path, "depth PNG (uint16 mm)")
    depth_mm = decode_depth(depth_img, str(ref.depth_path))
    mask = _read_mask(ref.path("mask.png"))
    H, W = mask.shape
    for p, a in ((ref.path("color.png"), color), (ref.depth_path, depth_mm)):
        if a.shape[:2] != (H, W):
            raise DatasetError(f"{p}: image is {a.shape[1]}x{a.shape[0]}, mask is {W}x{H}")
    try:
        frame = RGBDFrame.from_arrays(color, depth_mm, ref.intrinsics, depth_scale=1000.0)
    except PriorPoseError as e:
        raise DatasetError(f"{ref.prefix}: {e}") from e
    coord_path = ref.path("coord.png")
    nocs_map = None
    if (with_coord or fit_missing_poses) and coord_path.is_file():
        c = _open_image(coord_path, "NOCS coord PNG")
        if c.ndim != 3 or c.shape[:2] != (H, W):
            raise DatasetError(f"{coord_path}: expected an RGB image of {W}x{H}, got {c.shape}")
        nocs_map = decode_nocs_map(c, mask)
    meta = _read_meta(ref.path("meta.txt"))
    label_path = ref.path("label.pkl")
    label = _read_label(label_path) if label_path.is_file() else None
    row_of: dict[int, int] = {}
    if label is not None:
        ids = [int(i) for i in np.asarray(label["instance_ids"]).reshape(-1)]
        n = len(ids)
        row_of = {iid: k for k, iid in enumerate(ids)}
        rots = _arr(label, "rotations", n, (3, 3), label_path)
        trans = _arr(label, "translations", n, (3,), label_path)
        scales = _arr(label, "scales", n, (), label_path)
        # NOCS-unit extents: SPD's test labels call them "size", DPDN-style labels "sizes";
        # SPD's train labels have neither (the extents then come from the object models)
        size_key = next((k for k in ("size", "sizes") if k in label), None)
        sizes = _arr(label, size_key, n, (3,), label_path) if size_key else None
        handles = np.asarray(label.get("handle_visibility", np.ones(n)), dtype=bool).reshape(-1)
        bboxes = np.asarray(label["bboxes"]) if "bboxes" in label else None
        class_ids = [int(c) for c in np.asarray(label["class_ids"]).reshape(-1)]
        models = [str(m) for m in label["model_list"]]
    meta_ids = {m[0] for m in meta}
    objects: list[NocsObject] = []
    present = set(np.unique(mask).tolist())
    rows = list(meta)
    if label is not None:  # labelled instances missing from meta.txt still count
        rows += [(i, class_ids[k], models[k]) for i, k in row_of.items() if i not in meta_ids]
    for inst_id, cls_id, model_id in rows:
        if cls_id == 0:
            objects.append(NocsObject(inst_id, 0, None, None, None, None, None, True, model_id,
                                      True, pose_source="none"))
            continue
        if not 1 <= cls_id <= len(ref.categories):
            raise DatasetError(
                f"{ref.path('meta.txt')}: class id {cls_id} is not in 0..{len(ref.categories)} "
                f"(the class table {list(ref.categories)})"
            )
        cat = ref.categories[cls_id - 1]
        pts = _model_points(ref.prefix, ref.subset, model_id) if with_models else None
        R = t = s = size = bbox = None
        handle, source = True, "none"
        if inst_id in row_of:
            k = row_of[inst_id]
            R, t, s = rots[k], trans[k], float(scales[k])
            if sizes is not None:
                size_nocs = sizes[k]
            else:  # the model's extents, read for the size even when models are not attached
                model = pts if pts is not None else _model_points(ref.prefix, ref.subset,
                                                                   model_id)
                size_nocs = None if model is None else 2.0 * np.abs(model).max(0)
            size = None if size_nocs is None else s * np.asarray(size_nocs, dtype=np.float64)
            handle = bool(handles[k]) if k < len(handles) else True
            bbox = None if bboxes is None else np.asarray(bboxes[k], dtype=np.int64)
            source = "label"
        elif label is None and fit_missing_poses and nocs_map is not None and inst_id in present:
            fit = _fit_pose(nocs_map, frame.depth, mask == inst_id, ref.intrinsics)
            if fit is not None:
                R, t, s = fit
                ext = 2.0 * np.abs(pts).max(0) if pts is not None else None
                if ext is None:
                    m = nocs_map[mask == inst_id]
                    ext = 2.0 * np.nanmax(np.abs(m), 0)
                size, source = s * ext, "coord_fit"
        objects.append(NocsObject(inst_id, cls_id, cat, R, t, s, size, handle, model_id, False,
                                  pts, bbox, source))
    dets = (_read_detections(ref.results_path, (H, W), ref.categories)
            if ref.results_path is not None else None)
    return NocsFrame(ref, frame, mask, nocs_map, objects, dets)


# ----------------------------------------------------------------------------- scanning


def scan(
    root: str | Path | Iterable[FrameRef],
    min_points: int = 32,
    subset: str | None = None,
    limit: int | None = None,
) -> ScanReport:
    """Read every frame and report what a training or evaluation run could use.

    An object is usable when it has a pose and a size, is not a distractor, and has at least
    ``min_points`` mask pixels with valid depth.
    """
    refs = list(root) if not isinstance(root, (str, Path)) else list_frames(root, subset)
    if limit is not None:
        refs = refs[:limit]
    rep = ScanReport(n_frames=len(refs))
    cats: Counter[str] = Counter()
    for ref in refs:
        try:
            fr = read_frame(ref, with_models=True)
        except DatasetError as e:
            rep._skip("frame unreadable", str(e))
            continue
        usable = 0
        valid = fr.frame.valid_depth
        if not ref.path("label.pkl").is_file():
            rep._skip("frame has no _label.pkl (poses unknown)", ref.name)
        for o in fr.objects:
            if o.is_distractor:
                continue
            rep.n_objects += 1
            n_pts = int(np.count_nonzero((fr.instance_mask == o.instance_id) & valid))
            if not o.has_pose:
                rep._skip("object without pose or size", f"{ref.name}#{o.instance_id}")
            elif n_pts < min_points:
                rep._skip(f"object with < {min_points} depth points", f"{ref.name}#{o.instance_id}")
            else:
                usable += 1
                assert o.category is not None
                cats[o.category] += 1
        rep.n_objects_usable += usable
        if usable:
            rep.n_frames_usable += 1
        else:
            rep._skip("frame without usable objects", ref.name)
    rep.per_category = dict(sorted(cats.items()))
    return rep


# ----------------------------------------------------------------------------- writing


def _atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        make_readable(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _save_npy(path: str, arr: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, arr)


def _save_png(path: Path, arr: np.ndarray) -> None:
    _atomic(path, lambda tmp: Image.fromarray(arr).save(tmp, format="PNG", compress_level=1))


def write_frame(out_dir: str | Path, prefix: str, rendered: Any,
                categories: Iterable[str] = NOCS_CATEGORIES) -> Path:
    """Write a rendered frame in the NOCS layout; returns the label path (written last).

    ``rendered`` is a :class:`priorpose.synth.render.RenderedScene` (or anything with its
    ``frame, instance_mask, nocs_map, objects`` fields). Writes
    ``out_dir/{prefix}_{color,depth,mask,coord}.png``, ``_meta.txt`` (``inst_id cls_id
    model_id``, class 0 for distractors), and ``_label.pkl`` with the SPD test-label keys
    (objects with at least one visible pixel), plus ``out_dir/intrinsics.json`` and each
    model's points as ``out_dir/obj_models/points/{model_id}.npy``. Every file goes to a
    temporary name first; the label file is renamed last and marks the frame as complete.

    ``categories`` is the class table (class id ``k + 1`` is ``categories[k]``); one other
    than the NOCS categories goes to ``out_dir/categories.json``.

    Raises:
        DatasetError: an object's category is not in ``categories``.
    """
    categories = tuple(categories)
    out_dir = Path(out_dir)
    base = out_dir / prefix
    base.parent.mkdir(parents=True, exist_ok=True)
    stem = base.name

    def p(suffix: str) -> Path:
        return base.parent / f"{stem}_{suffix}"

    frame = rendered.frame
    cam_file = out_dir / "intrinsics.json"
    if not cam_file.is_file():
        _atomic(cam_file, lambda tmp: frame.intrinsics.save(tmp))
    write_categories(out_dir, categories)
    unknown = sorted({o.category for o in rendered.objects
                      if not o.is_distractor and o.category not in categories})
    if unknown:
        raise DatasetError(f"objects of categories {unknown} are not in the class table "
                           f"{list(categories)}")
    mask = np.asarray(rendered.instance_mask, dtype=np.uint8)
    _save_png(p("color.png"), np.ascontiguousarray(frame.color, dtype=np.uint8))
    d = np.nan_to_num(np.asarray(frame.depth, dtype=np.float64), nan=0.0)
    _save_png(p("depth.png"), np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16))
    _save_png(p("mask.png"), mask)
    _save_png(p("coord.png"), encode_nocs_map(rendered.nocs_map))

    model_dir = out_dir / "obj_models" / "points"
    model_dir.mkdir(parents=True, exist_ok=True)
    meta_lines, rows = [], []
    present = set(np.unique(mask).tolist())
    for o in rendered.objects:
        cls_id = 0 if o.is_distractor else categories.index(o.category) + 1
        meta_lines.append(f"{int(o.instance_id)} {cls_id} {o.model_id}")
        if o.is_distractor:
            continue
        mp = model_dir / f"{o.model_id}.npy"
        if getattr(o, "model_points", None) is not None and not mp.is_file():
            pts = np.asarray(o.model_points, dtype=np.float32)
            _atomic(mp, lambda tmp, pts=pts: _save_npy(tmp, pts))
        if int(o.instance_id) in present:
            rows.append((o, cls_id))
    _atomic(p("meta.txt"), lambda tmp: Path(tmp).write_text("\n".join(meta_lines) + "\n"))

    n = len(rows)
    bboxes = np.zeros((n, 4), dtype=np.int32)
    for k, (o, _) in enumerate(rows):
        ys, xs = np.nonzero(mask == int(o.instance_id))
        bboxes[k] = [ys.min(), xs.min(), ys.max() + 1, xs.max() + 1]
    scales = np.array([float(o.scale) for o, _ in rows], dtype=np.float64)
    rots = np.array([np.asarray(o.rotation) for o, _ in rows], dtype=np.float64).reshape(n, 3, 3)
    trans = np.array([np.asarray(o.translation) for o, _ in rows], dtype=np.float64).reshape(n, 3)
    size_nocs = np.array([np.asarray(o.size) / float(o.scale) for o, _ in rows]).reshape(n, 3)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = rots * scales[:, None, None]
    poses[:, :3, 3] = trans
    label = {
        "class_ids": np.array([c for _, c in rows], dtype=np.int64),
        "bboxes": bboxes,
        "scales": scales.astype(np.float32),
        "rotations": rots.astype(np.float32),
        "translations": trans.astype(np.float32),
        "instance_ids": [int(o.instance_id) for o, _ in rows],
        "model_list": [str(o.model_id) for o, _ in rows],
        "size": size_nocs.astype(np.float32),
        "poses": poses.astype(np.float32),
        "handle_visibility": np.array([bool(o.handle_visible) for o, _ in rows], dtype=bool),
    }
    safe_pickle.dump(label, p("label.pkl"))
    return p("label.pkl")

