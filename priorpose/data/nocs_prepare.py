"""From the official NOCS release to what training and evaluation read (``priorpose prepare nocs``).

The release (NOCS ``README``; SPD ``readme.md`` for the folder names)::

    ROOT/CAMERA/{train,val}/XXXXX/XXXX_{color,depth,mask,coord}.png, XXXX_meta.txt
    ROOT/Real/{train,test}/scene_K/XXXX_{color,depth,mask,coord}.png, XXXX_meta.txt
    ROOT/camera_full_depths/{train,val}/XXXXX/XXXX_composed.png        (optional)
    ROOT/obj_models/{train,val}/<synset>/<model_id>/model.obj          (CAMERA meshes)
    ROOT/obj_models/{real_train,real_test}/<name>.obj, <name>.txt      (REAL meshes and extents, m)
    ROOT/gts/{val,real_test}/results_{val,real_test}_<folder>_<XXXX>.pkl   (test poses)
    results/nocs_results/{val,real_test}/results_{val,test}_<folder>_<XXXX>.pkl  (optional)

:func:`prepare_nocs` writes into ``OUT`` (``ROOT`` by default), with no other project's code:

- ``obj_models/{camera_train,camera_val,real_train,real_test}.pkl`` (model id -> ``(1024, 3)``
  float64 points, NOCS units) and ``obj_models/mug_meta.pkl`` (mug id -> ``[shift (3,),
  scale]``), SPD's files;
- ``_label.pkl`` per usable frame with SPD's keys (train frames: ``class_ids, bboxes, scales,
  rotations, translations, instance_ids, model_list``; test frames also ``size, poses,
  handle_visibility``);
- ``priors/{category}.npz``: the mean shape of each category's train models;
- ``prepare_nocs.json``: the report (frames and instances skipped, and why).

Every rule (what is rejected, how poses are fitted, how models are normalised) is SPD's
``preprocess/pose_data.py`` / ``preprocess/shape_data.py`` or NOCS's ``dataset.py`` /
``aligning.py``, listed with its source in docs/datasets.md ("From download to the paper's
table"). With ``OUT != ROOT`` the labelled frames' files are symbolic links into ``ROOT``.

Resumable: every file is written to a temporary name and renamed; each frame's outcome is
appended to ``OUT/.prepare_nocs/frames.jsonl``; a rerun skips frames with an outcome (or a
label) and models and priors already written.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import zlib
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.core.prior import NOCS_CATEGORIES
from priorpose.data import safe_pickle
from priorpose.errors import DatasetError, PriorPoseError

__all__ = [
    "SubsetSpec",
    "SUBSETS",
    "NOCS_SYNSETS",
    "MIN_DEPTH_PIXELS",
    "PrepareReport",
    "prepare_nocs",
    "normalize_model_points",
    "mug_recentring",
    "release_mesh",
    "estimate_handle_visible",
]

#: ShapeNet synset -> NOCS category of the CAMERA meshes (SPD ``shape_data.py``); the other
#: synsets of ``obj_models/{train,val}`` are distractors and are not sampled.
NOCS_SYNSETS: dict[str, str] = {
    "02876657": "bottle", "02880940": "bowl", "02942699": "camera", "02946921": "can",
    "03642806": "laptop", "03797390": "mug",
}

#: Instances of these models are never labelled and the models not sampled (SPD: "improper"
#: CAMERA train mug mesh, ``pose_data.py`` and ``shape_data.py``).
EXCLUDED_MODELS: frozenset[str] = frozenset({"b9be7cfe653740eb7633a2dd89cec754"})

#: Hand-set mug re-centring shifts (NOCS units, z-flipped model frame) of six CAMERA mugs whose
#: handle breaks the generic rule (SPD ``shape_data.py`` ``special_cases``).
MUG_SPECIAL_SHIFTS: dict[str, tuple[float, float, float]] = {
    "3a7439cfaa9af51faf1af397e14a566d": (0.115, 0.0, 0.0),
    "5b0c679eb8a2156c4314179664d18101": (0.083, 0.0, -0.044),
    "649a51c711dc7f3b32e150233fdd42e9": (0.0, 0.0, -0.017),
    "bf2b5e941b43d030138af902bc222a59": (0.0534, 0.0, 0.0),
    "ca198dc3f7dc0cacec6338171298c66b": (0.120, 0.0, 0.0),
    "f42a9784d165ad2f5e723252788c3d6e": (0.117, 0.0, -0.026),
}

#: An instance needs this many mask pixels with depth > 0 to be labelled (SPD ``process_data``).
MIN_DEPTH_PIXELS = 64

#: A frame with an instance box wider than 600 or taller than 440 px (of 640x480) is a
#: rendering error and is dropped whole (SPD ``process_data``); scaled to other image sizes.
FULL_IMAGE_BOX_PX = (600, 440, 640, 480)

#: SPD matches a test instance to a NOCS result by class and ``sum |box - gt_box| <= 5`` px.
BOX_MATCH_PX = 5

#: Model points and the area-uniform samples they are farthest-point-sampled from (SPD: 1024
#: points from ``3 * 1024`` samples).
MODEL_POINTS, MODEL_OVERSAMPLE = 1024, 3

#: Handle-visibility estimate (no ``nocs_results``): the handle is visible when at least this
#: fraction of the mug's pixels (and at least :data:`HANDLE_MIN_PIXELS`) lie beyond
#: ``HANDLE_MARGIN`` times the body radius along +x in the re-centred mug frame.
HANDLE_MIN_FRACTION, HANDLE_MIN_PIXELS, HANDLE_MARGIN = 0.01, 3, 1.1

_FRAME_FILES = ("color.png", "coord.png", "depth.png", "mask.png", "meta.txt")
_LOG_DIR = ".prepare_nocs"
_FORMAT = "priorpose-prepare-nocs/1"


@dataclass(frozen=True)
class SubsetSpec:
    """One subset of the release and the rules that label it.

    Attributes:
        name: ``"CAMERA/train"``, ``"CAMERA/val"``, ``"Real/train"`` or ``"Real/test"``.
        models: the model set (``obj_models/{models}.pkl``), e.g. ``"camera_train"``.
        mesh_folder: ``obj_models/{mesh_folder}`` holds its meshes.
        source: ``"camera"`` (ShapeNet meshes, z flipped against the coord maps) or ``"real"``
            (scanned meshes in metres with their extents).
        pose: how train poses are fitted: ``"umeyama"`` (CAMERA, RANSAC similarity of the coord
            map to the depth) or ``"pnp"`` (REAL, PnP of the coord map scaled by the model's
            known size); ``"gts"``: test poses from ``gts/`` (else the NOCS alignment).
        gts: ``gts/{gts}/results_{gts}_<folder>_<XXXX>.pkl`` (test subsets).
        nocs_results: ``nocs_results/{nocs_results}/results_{tag}_<folder>_<XXXX>.pkl``.
        tag: the split word in the NOCS and Mask R-CNN results' file names (``val``, ``test``).
    """

    name: str
    models: str
    mesh_folder: str
    source: str
    pose: str
    gts: str | None = None
    nocs_results: str | None = None
    tag: str | None = None

    @property
    def test(self) -> bool:
        """Test labels (with ``size``, ``poses``, ``handle_visibility``)."""
        return self.pose == "gts"


#: The four subsets, in processing order.
SUBSETS: dict[str, SubsetSpec] = {s.name: s for s in (
    SubsetSpec("CAMERA/train", "camera_train", "train", "camera", "umeyama"),
    SubsetSpec("Real/train", "real_train", "real_train", "real", "pnp"),
    SubsetSpec("CAMERA/val", "camera_val", "val", "camera", "gts", "val", "val", "val"),
    SubsetSpec("Real/test", "real_test", "real_test", "real", "gts", "real_test", "real_test",
               "test"),
)}


# ----------------------------------------------------------------------------- models


@dataclass(frozen=True)
class _Model:
    models: str
    model_id: str
    category: str
    mesh: str
    source: str
    extents: str | None = None


def _list_models(root: Path, keys: Iterable[str], skipped: dict[str, Counter[str]],
                 examples: dict[str, dict[str, list[str]]]) -> dict[str, list[_Model]]:
    """The category models of each model set in ``root/obj_models`` (sorted)."""
    specs = {s.models: s for s in SUBSETS.values()}
    out: dict[str, list[_Model]] = {}
    for key in keys:
        spec = specs[key]
        folder = root / "obj_models" / spec.mesh_folder
        found: list[_Model] = []
        skip, ex = skipped.setdefault(key, Counter()), examples.setdefault(key, {})

        def note(reason: str, what: str, skip=skip, ex=ex) -> None:
            skip[reason] += 1
            if len(ex.setdefault(reason, [])) < 5:
                ex[reason].append(what)

        if not folder.is_dir():
            note("mesh folder missing", str(folder))
            out[key] = found
            continue
        if spec.source == "camera":
            for synset in sorted(p for p in folder.iterdir() if p.is_dir()):
                cat = NOCS_SYNSETS.get(synset.name)
                if cat is None:
                    continue  # distractor synsets
                for inst in sorted(p for p in synset.iterdir() if p.is_dir()):
                    if inst.name in EXCLUDED_MODELS:
                        note("excluded model (SPD: improper mesh)", inst.name)
                    elif not (inst / "model.obj").is_file():
                        note("no model.obj", str(inst))
                    else:
                        found.append(_Model(key, inst.name, cat, str(inst / "model.obj"), "camera"))
        else:
            for obj in sorted(folder.glob("*.obj")):
                cat = obj.stem.split("_")[0]
                txt = obj.with_suffix(".txt")
                if cat not in NOCS_CATEGORIES:
                    note("name does not start with a NOCS category", obj.name)
                elif not txt.is_file():
                    note("no extents file <name>.txt", obj.name)
                else:
                    found.append(_Model(key, obj.stem, cat, str(obj), "real", str(txt)))
        out[key] = found
    return out


def mug_recentring(points: np.ndarray, model_id: str = "") -> tuple[np.ndarray, float]:
    """SPD's mug re-centring of ``(P, 3)`` NOCS points: ``(shift, scale)``.

    The origin moves onto the body's symmetry axis (``shift = [(min z - max z) / 2 - min x,
    0, 0]``, the handle along +x; six CAMERA mugs have hand-set shifts,
    :data:`MUG_SPECIAL_SHIFTS`) and the box diagonal of the shifted points becomes 1:
    ``p_new = scale * (p + shift)``, ``scale = 1 / ||2 max |p + shift| ||``.
    """
    p = np.asarray(points, dtype=np.float64)
    if model_id in MUG_SPECIAL_SHIFTS:
        shift = np.array(MUG_SPECIAL_SHIFTS[model_id], dtype=np.float64)
    else:
        shift = np.array([(p[:, 2].min() - p[:, 2].max()) / 2 - p[:, 0].min(), 0.0, 0.0])
    size = 2 * np.abs(p + shift).max(0)
    return shift, float(1.0 / np.linalg.norm(size))


def normalize_model_points(points: np.ndarray, source: str, category: str, model_id: str = "",
                           extents_m: np.ndarray | None = None,
                           mug: tuple[np.ndarray, float] | None = None,
                           ) -> tuple[np.ndarray, tuple[np.ndarray, float] | None]:
    """Mesh samples (or vertices) -> SPD's model points (NOCS units) and, for mugs,
    ``(shift, scale)``.

    ``source="camera"``: the ShapeNet mesh's z is flipped (the coord maps' frame);
    ``"real"``: divided by ``||extents_m||`` (the scanned mesh is in metres). Mugs are then
    re-centred: by ``mug`` when given (e.g. the ``mug_meta.pkl`` entry the labels were made
    with), else by :func:`mug_recentring` of the points.
    """
    p = np.asarray(points, dtype=np.float64)
    if source == "camera":
        p = p * np.array([1.0, 1.0, -1.0])
    elif source == "real":
        if extents_m is None:
            raise DatasetError(f"model {model_id}: a REAL model needs its extents (m)")
        p = p / float(np.linalg.norm(np.asarray(extents_m, dtype=np.float64)))
    else:
        raise DatasetError(f"model source {source!r} is not valid. Valid: ['camera', 'real']")
    if category != "mug":
        return p, None
    if mug is None:
        mug = mug_recentring(p, model_id)
    shift, scale = np.asarray(mug[0], dtype=np.float64), float(mug[1])
    return scale * (p + shift), (shift, scale)


def release_mesh(obj_models: str | Path, model_id: str
                 ) -> tuple[np.ndarray, np.ndarray, str] | None:
    """A model's mesh from the release's ``obj_models`` folder, in SPD's NOCS frame.

    Looks for ``obj_models/{train,val}/<synset>/<model_id>/model.obj`` (CAMERA, a NOCS
    synset) and ``obj_models/{real_train,real_test}/<model_id>.obj`` with its ``.txt`` extents
    (REAL), and normalises the vertices as :func:`normalize_model_points` does the model points:
    z flipped (CAMERA) or divided by ``||extents||`` (REAL); a mug is re-centred with its entry
    in ``obj_models/mug_meta.pkl`` when there is one (what the labels' poses were re-centred
    with), else by :func:`mug_recentring` of the vertices.

    Returns:
        ``(vertices (V, 3) float64 NOCS units, triangles (F, 3) int64, path)``, or None when no
        mesh of that id is there.

    Raises:
        DatasetError: the mesh or its extents cannot be read.
    """
    from priorpose.synth.meshes.user import read_triangle_mesh

    root = Path(obj_models)
    found: tuple[Path, str, str, Path | None] | None = None
    for spec in SUBSETS.values():
        folder = root / spec.mesh_folder
        if not folder.is_dir():
            continue
        if spec.source == "camera":
            for synset, cat in NOCS_SYNSETS.items():
                mesh = folder / synset / model_id / "model.obj"
                if mesh.is_file():
                    found = (mesh, "camera", cat, None)
                    break
        else:
            mesh = folder / f"{model_id}.obj"
            if mesh.is_file():
                found = (mesh, "real", model_id.split("_")[0], mesh.with_suffix(".txt"))
        if found is not None:
            break
    if found is None:
        return None
    path, source, category, extents = found
    mesh = read_triangle_mesh(path, DatasetError, materials=False)
    extents_m = None
    if source == "real":
        if extents is None or not extents.is_file():
            raise DatasetError(f"{path}: a REAL mesh needs its extents file {extents} (m)")
        extents_m = _read_extents(str(extents))
    mug = None
    if category == "mug" and (root / "mug_meta.pkl").is_file():
        mug = safe_pickle.load(root / "mug_meta.pkl").get(model_id)
    v, _ = normalize_model_points(mesh.vertices, source, category, model_id, extents_m, mug)
    return v, np.asarray(mesh.faces, dtype=np.int64), str(path)


def _read_extents(path: str) -> np.ndarray:
    try:
        dims = np.loadtxt(path, dtype=np.float64).reshape(-1)
    except (OSError, ValueError) as e:
        raise DatasetError(f"cannot read model extents {path}: {e}") from e
    if dims.shape != (3,) or not np.all(dims > 0):
        raise DatasetError(f"{path}: expected 3 positive extents (m), got {dims.tolist()}")
    return dims


def _sample_model(args: tuple[_Model, int, int]) -> tuple[_Model, np.ndarray | None, Any, str]:
    """One model's points: ``(model, points, mug (shift, scale) | None, error)``."""
    import trimesh

    from priorpose.geometry.sampling import farthest_point_sampling
    from priorpose.synth.meshes.user import read_triangle_mesh

    m, n, seed = args
    try:
        mesh = read_triangle_mesh(m.mesh, DatasetError, materials=False)
        extents = _read_extents(m.extents) if m.extents else None
        rs = (zlib.crc32(m.model_id.encode()) ^ int(seed)) & 0x7FFFFFFF
        pts, _ = trimesh.sample.sample_surface(mesh, MODEL_OVERSAMPLE * n, seed=rs)
        pts = np.asarray(pts, dtype=np.float64)
        pts = pts[farthest_point_sampling(pts, n, seed=None)]  # from the first, as SPD
        pts, mug = normalize_model_points(pts, m.source, m.category, m.model_id, extents)
    except PriorPoseError as e:
        return m, None, None, str(e)
    return m, pts, mug, ""


def _prepare_models(root: Path, out: Path, listed: dict[str, list[_Model]],
                    skipped: dict[str, Counter[str]], examples: dict[str, dict[str, list[str]]],
                    pool: Any, seed: int, report: PrepareReport, progress: bool
                    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, list]]:
    """Write (or read back) the model pickles and ``mug_meta.pkl``; returns the model points
    per set and the mug table ``id -> [shift, scale]``."""
    from tqdm import tqdm

    mdir = out / "obj_models"
    mdir.mkdir(parents=True, exist_ok=True)
    mug_path = mdir / "mug_meta.pkl"
    mug_meta: dict[str, list] = dict(safe_pickle.load(mug_path)) if mug_path.is_file() else {}
    points: dict[str, dict[str, np.ndarray]] = {}
    for key in listed:
        path = mdir / f"{key}.pkl"
        models = listed[key]
        cats = {m.model_id: m.category for m in models}
        given = root / "obj_models" / f"{key}.pkl"
        if not models and not path.is_file() and given.is_file():
            path = given  # no meshes, but SPD's pickle of this set (and its mug_meta.pkl)
            if (root / "obj_models" / "mug_meta.pkl").is_file():
                mug_meta = {**safe_pickle.load(root / "obj_models" / "mug_meta.pkl"),
                            **mug_meta}
        if path.is_file():
            points[key] = {str(k): np.asarray(v) for k, v in safe_pickle.load(path).items()}
            todo = [m for m in models if m.category == "mug" and m.model_id not in mug_meta]
            if not todo:  # written before (or given): kept as it is
                report.models[key] = {**_model_summary(points[key], cats, skipped[key],
                                                       examples[key], resumed=True),
                                      "file": str(path)}
                continue
        if not models:  # nothing to sample: never overwrite a pickle with an empty one
            points[key] = {}
            report.models[key] = _model_summary({}, cats, skipped[key], examples[key])
            continue
        jobs = [(m, MODEL_POINTS, seed) for m in models]
        got: dict[str, np.ndarray] = {}
        it = pool.imap_unordered(_sample_model, jobs, chunksize=4) if pool else map(
            _sample_model, jobs)
        for m, pts, mug, err in tqdm(it, total=len(jobs), desc=f"models {key}", unit="model",
                                    disable=not progress):
            if err:
                skipped[key]["unreadable mesh"] += 1
                ex = examples[key].setdefault("unreadable mesh", [])
                if len(ex) < 5:
                    ex.append(err)
                continue
            got[m.model_id] = pts
            if mug is not None:
                mug_meta[m.model_id] = [mug[0], mug[1]]
        points[key] = {k: got[k] for k in sorted(got)}
        safe_pickle.dump(points[key], path)
        report.models[key] = _model_summary(points[key], cats, skipped[key], examples[key])
    if mug_meta and (not mug_path.is_file() or set(safe_pickle.load(mug_path)) != set(mug_meta)):
        safe_pickle.dump(mug_meta, mug_path)
    return points, mug_meta


def _model_summary(points: dict, cats: dict[str, str], skipped: Counter[str],
                   examples: dict[str, list[str]], resumed: bool = False) -> dict[str, Any]:
    per_cat = Counter(cats.get(k, k.split("_")[0]) for k in points)
    return {"models": len(points), "per_category": dict(sorted(per_cat.items())),
            "skipped": dict(skipped), "examples": examples, "resumed": resumed}


def _prepare_priors(out: Path, points: dict[str, dict[str, np.ndarray]], listed_cats: dict,
                    n_points: int, iterations: int, seed: int, report: PrepareReport) -> None:
    """``OUT/priors/{category}.npz``: the mean shape of the train models of each category."""
    from priorpose.core.prior import CategoryPrior, default_symmetry
    from priorpose.priors.builder import chamfer_distance, mean_shape

    train = [k for k in ("camera_train", "real_train") if k in points]
    for cat in NOCS_CATEGORIES:
        path = out / "priors" / f"{cat}.npz"
        insts = [(k, mid) for k in train for mid in sorted(points[k])
                 if listed_cats.get(mid) == cat]
        if path.is_file():
            report.priors[cat] = {"file": str(path), "instances": len(insts), "resumed": True}
            continue
        if not insts:
            report.priors[cat] = {"file": None, "instances": 0,
                                  "note": "no train models of this category"}
            continue
        samples = [np.asarray(points[k][mid], dtype=np.float32) for k, mid in insts]
        pts = mean_shape(samples, n_points, iterations, seed=seed)
        cd = float(np.mean([chamfer_distance(pts, s) for s in samples[:64]]))
        sets = sorted({k for k, _ in insts})
        prov = (f"priorpose prepare nocs: mean shape of {len(insts)} NOCS train models "
                f"({', '.join(sets)}; SPD-normalised {MODEL_POINTS} points each), {n_points} "
                f"points, Adam {iterations} steps, seed {seed}; mean CD to instances {cd:.5f}")
        CategoryPrior(cat, pts, default_symmetry(cat), prov).save(path)
        report.priors[cat] = {"file": str(path), "instances": len(insts),
                              "mean_chamfer_to_instances": round(cd, 6)}


# ----------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class _Tables:
    """What a frame worker needs of the models (sent once per worker)."""

    sizes: dict[str, dict[str, np.ndarray]]  # model set -> id -> (3,) NOCS extents
    mugs: dict[str, tuple[np.ndarray, float, float]]  # id -> (shift, scale, body radius)
    real_scale: dict[str, float]  # REAL model id -> ||extents|| (m)


@dataclass(frozen=True)
class _Job:
    prefix: str
    out_prefix: str
    subset: str
    name: str
    K: tuple[float, float, float, float]
    gts: str | None
    nocs_results: str | None
    link: bool
    seed: int
    tables: str  # the pickled _Tables, read once per process


_TABLES: dict[str, _Tables] = {}


def _tables(path: str) -> _Tables:
    """The model tables of a run (``OUT/.prepare_nocs/tables.pkl``), read once per process."""
    if path not in _TABLES:
        d = safe_pickle.load(path)
        _TABLES.clear()
        _TABLES[path] = _Tables(d["sizes"], {k: (np.asarray(v[0]), float(v[1]), float(v[2]))
                                             for k, v in d["mugs"].items()}, d["real_scale"])
    return _TABLES[path]


def _rejected(job: _Job, reason: str, detail: str = "", **extra: Any) -> dict[str, Any]:
    return {"subset": job.subset, "frame": job.name, "status": "rejected", "reason": reason,
            "detail": detail, **extra}


def estimate_handle_visible(nocs_points: np.ndarray, shift: np.ndarray, scale: float,
                            body_radius: float) -> bool:
    """Whether a mug's handle shows in its coord-map pixels (when no annotation is given).

    ``nocs_points`` ``(N, 3)``: the mug's observed NOCS coordinates in the original NOCS frame
    (the coord map); ``shift``, ``scale``: its re-centring (:func:`mug_recentring`);
    ``body_radius``: the body's radius in the re-centred frame (``max |z|`` of the model
    points). Visible when at least :data:`HANDLE_MIN_FRACTION` of the points (and
    :data:`HANDLE_MIN_PIXELS`) lie at ``x > HANDLE_MARGIN * body_radius``. An estimate of
    ours: NOCS's annotation is not in the release (only in its ``nocs_results``).
    """
    q = scale * (np.asarray(nocs_points, dtype=np.float64) + shift)
    n = int(np.count_nonzero(q[:, 0] > HANDLE_MARGIN * body_radius))
    return n >= max(HANDLE_MIN_PIXELS, HANDLE_MIN_FRACTION * len(q))


def _box(inst_mask: np.ndarray) -> np.ndarray:
    ys = np.nonzero(np.any(inst_mask, axis=1))[0]
    xs = np.nonzero(np.any(inst_mask, axis=0))[0]
    return np.array([ys[0], xs[0], ys[-1] + 1, xs[-1] + 1], dtype=np.int64)  # x2, y2 exclusive


def _pose_umeyama(nocs: np.ndarray, depth_mm: np.ndarray, valid: np.ndarray, K, rng):
    """NOCS alignment (RANSAC similarity) in millimetres; ``(s, R, t)`` in metres or None."""
    from priorpose.geometry.similarity import ransac_umeyama

    fx, fy, cx, cy = K
    vs, us = np.nonzero(valid)
    z = depth_mm[vs, us].astype(np.float64)
    pts = np.stack([(us - cx) * z / fx, (vs - cy) * z / fy, z], 1)
    fit = ransac_umeyama(nocs[vs, us].astype(np.float64), pts, rng)
    if fit is None:
        return None
    f = fit.transform
    return f.s / 1000.0, f.R, f.t / 1000.0


def _pose_pnp(nocs: np.ndarray, depth_mm: np.ndarray, inst: np.ndarray, valid: np.ndarray,
              s: float, K):
    """SPD's REAL train pose: PnP of ``s * nocs`` over the mask's pixels; ``(R, t)`` or None."""
    from priorpose.geometry.pnp import solve_pnp
    from priorpose.geometry.similarity import umeyama

    fx, fy, cx, cy = K
    Km = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    vs, us = np.nonzero(inst)
    obj = s * nocs[vs, us].astype(np.float64)
    vv, uu = np.nonzero(valid)
    z = depth_mm[vv, uu].astype(np.float64) / 1000.0
    start = umeyama(s * nocs[vv, uu].astype(np.float64),
                    np.stack([(uu - cx) * z / fx, (vv - cy) * z / fy, z], 1), with_scale=False)
    fit = solve_pnp(obj, np.stack([us, vs], 1).astype(np.float64), Km, init=(start.R, start.t))
    if not (np.all(np.isfinite(fit.R)) and np.all(np.isfinite(fit.t)) and fit.t[2] > 0):
        return None
    return fit.R, fit.t


def _link_frame(job: _Job) -> None:
    src, dst = Path(job.prefix), Path(job.out_prefix)
    dst.parent.mkdir(parents=True, exist_ok=True)
    for suffix in _FRAME_FILES:
        link = dst.parent / f"{dst.name}_{suffix}"
        if not link.is_symlink() and not link.exists():
            os.symlink(src.parent.resolve() / f"{src.name}_{suffix}", link)


def _prepare_frame(job: _Job) -> dict[str, Any]:
    """Label one frame: its outcome (JSON-ready); the label is written when it is usable."""
    from priorpose.core.images import read_image
    from priorpose.data.nocs_format import _read_mask, _read_meta, decode_depth, decode_nocs_map

    tables = _tables(job.tables)
    spec = SUBSETS[job.subset]
    p = Path(job.prefix)
    missing = [s for s in _FRAME_FILES if not (p.parent / f"{p.name}_{s}").is_file()]
    if missing:
        return _rejected(job, "missing file", ", ".join(missing))
    try:
        path = p.parent / f"{p.name}_depth.png"
        depth = decode_depth(read_image(path, "depth PNG", error=DatasetError), str(path))
        mask = _read_mask(p.parent / f"{p.name}_mask.png")
        coord = read_image(p.parent / f"{p.name}_coord.png", "coord PNG", error=DatasetError)
        if coord.ndim != 3 or coord.shape[:2] != mask.shape or depth.shape != mask.shape:
            raise DatasetError(f"{job.prefix}: mask {mask.shape}, depth {depth.shape} and "
                               f"coord {coord.shape} differ in size")
        nocs = decode_nocs_map(coord, mask)
        meta = _read_meta(p.parent / f"{p.name}_meta.txt")
    except PriorPoseError as e:
        return _rejected(job, "unreadable file", str(e))
    H, W = mask.shape
    present = set(np.unique(mask).tolist()) - {255}
    meta_cls: dict[int, int] = {}
    for inst_id, cls_id, _ in meta:
        meta_cls[inst_id] = cls_id
    nocs_order = [i for i in sorted(present) if meta_cls.get(i, 0) != 0]  # NOCS's gts order
    dropped: Counter[str] = Counter()
    extra = {"distractors": sum(1 for _, c, _ in meta if c == 0),
             "masked_not_in_meta": len([i for i in present if i not in meta_cls])}
    box_w, box_h, full_w, full_h = FULL_IMAGE_BOX_PX
    max_w, max_h = box_w * W / full_w, box_h * H / full_h
    valid_depth = depth > 0
    kept: list[tuple[int, int, str, np.ndarray, np.ndarray, np.ndarray]] = []
    for inst_id, cls_id, model_id in meta:
        if cls_id == 0:
            continue
        if inst_id not in present:
            dropped["in meta.txt, not in the mask"] += 1
            continue
        if model_id in EXCLUDED_MODELS:
            dropped["excluded model (SPD: improper mesh)"] += 1
            continue
        inst = mask == inst_id
        box = _box(inst)
        if box[3] - box[1] > max_w or box[2] - box[0] > max_h:
            return _rejected(job, "an object covers the image (rendering error)",
                             f"instance {inst_id} box {box.tolist()}", **extra)
        valid = inst & valid_depth
        if int(np.count_nonzero(valid)) < MIN_DEPTH_PIXELS:
            dropped[f"fewer than {MIN_DEPTH_PIXELS} valid depth pixels"] += 1
            continue
        if not 1 <= cls_id <= len(NOCS_CATEGORIES):
            dropped["class id outside 1..6"] += 1
            continue
        if model_id not in tables.sizes.get(spec.models, {}):
            dropped[f"model not in obj_models/{spec.models}"] += 1
            continue
        if NOCS_CATEGORIES[cls_id - 1] == "mug" and model_id not in tables.mugs:
            dropped["mug without its re-centring (obj_models/mug_meta.pkl)"] += 1
            continue
        if spec.pose == "pnp" and model_id not in tables.real_scale:
            dropped[f"no extents obj_models/{spec.mesh_folder}/<model>.txt (PnP scale)"] += 1
            continue
        kept.append((inst_id, cls_id, model_id, inst, valid, box))
    if not kept:
        return _rejected(job, "no valid instance", "", dropped=dict(dropped), **extra)
    try:
        return _label_frame(job, spec, tables, kept, nocs, depth, nocs_order, dropped, extra)
    except (PriorPoseError, ValueError, np.linalg.LinAlgError) as e:  # a degenerate fit
        return _rejected(job, "pose fit error", f"{type(e).__name__}: {e}", **extra)


def _label_frame(job: _Job, spec: SubsetSpec, tables: _Tables, kept: list, nocs: np.ndarray,
                 depth: np.ndarray, nocs_order: list[int], dropped: Counter[str],
                 extra: dict[str, Any]) -> dict[str, Any]:
    """The poses, the SPD label and its file of a frame's kept instances; the outcome."""
    # poses: (s, R, t) in the original NOCS frame of each kept instance
    poses: list[tuple[float, np.ndarray, np.ndarray]] = []
    sources: Counter[str] = Counter()
    rts = None
    if spec.pose == "gts" and job.gts is not None:
        try:
            gts = safe_pickle.load(job.gts)
            rts = np.asarray(gts["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
        except (PriorPoseError, KeyError, TypeError, ValueError) as e:
            return _rejected(job, "unreadable gts file", f"{job.gts}: {e}", **extra)
        if len(rts) != len(nocs_order):
            return _rejected(job, "gts poses do not match the masked instances",
                             f"{len(rts)} poses for {len(nocs_order)} instances", **extra)
    rng = np.random.default_rng([int(job.seed), zlib.crc32(f"{job.subset}/{job.name}".encode())])
    for inst_id, _, model_id, inst, valid, _ in kept:
        if rts is not None:
            sRT = rts[nocs_order.index(inst_id)]
            s = float(np.cbrt(np.linalg.det(sRT[:3, :3])))
            poses.append((s, sRT[:3, :3] / s, sRT[:3, 3].copy()))
            sources["gts"] += 1
        elif spec.pose == "pnp":
            s = tables.real_scale[model_id]
            fit = _pose_pnp(nocs, depth, inst, valid, s, job.K)
            if fit is None:
                return _rejected(job, "PnP failed", f"instance {inst_id}", **extra)
            poses.append((s, fit[0], fit[1]))
            sources["pnp"] += 1
        else:
            fit = _pose_umeyama(nocs, depth, valid, job.K, rng)
            if fit is None:
                return _rejected(job, "alignment failed (RANSAC inlier ratio < 0.1)",
                                 f"instance {inst_id}", **extra)
            poses.append(fit)
            sources["coord_fit" if spec.pose == "umeyama" else "coord_fit (no gts file)"] += 1

    # SPD's mug re-labelling: the origin on the symmetry axis, the re-centred model's scale
    n = len(kept)
    scales, rots, trans = np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3))
    for k, ((_, cls_id, model_id, *_), (s, R, t)) in enumerate(zip(kept, poses)):
        if NOCS_CATEGORIES[cls_id - 1] == "mug":
            shift, s0, _ = tables.mugs[model_id]
            t, s = t - s * R @ shift, s / s0
        scales[k], rots[k], trans[k] = s, R, t
    boxes = np.array([b for *_, b in kept], dtype=np.int32).reshape(n, 4)
    label: dict[str, Any] = {
        "class_ids": [int(c) for _, c, *_ in kept],
        "bboxes": boxes,
        "scales": scales.astype(np.float32),
        "rotations": rots.astype(np.float32),
        "translations": trans.astype(np.float32),
        "instance_ids": [int(i) for i, *_ in kept],
        "model_list": [str(m) for _, _, m, *_ in kept],
    }
    handle_sources: Counter[str] = Counter()
    if spec.test:
        handles = _handle_visibility(job, kept, nocs, tables, handle_sources)
        poses44 = np.tile(np.eye(4), (n, 1, 1))
        poses44[:, :3, :3] = scales[:, None, None] * rots
        poses44[:, :3, 3] = trans
        label = {
            "class_ids": np.array(label["class_ids"]), "bboxes": boxes,
            "instance_ids": label["instance_ids"], "model_list": label["model_list"],
            "size": np.array([tables.sizes[spec.models][m] for _, _, m, *_ in kept],
                             dtype=np.float64).reshape(n, 3),
            "scales": label["scales"], "rotations": label["rotations"],
            "translations": label["translations"], "poses": poses44.astype(np.float32),
            "handle_visibility": np.array(handles, dtype=np.int64),
        }
    if job.link:
        _link_frame(job)
    out = Path(job.out_prefix)
    out.parent.mkdir(parents=True, exist_ok=True)
    safe_pickle.dump(label, out.parent / f"{out.name}_label.pkl")
    return {"subset": job.subset, "frame": job.name, "status": "written", "instances": n,
            "per_category": dict(Counter(NOCS_CATEGORIES[c - 1] for _, c, *_ in kept)),
            "dropped": dict(dropped), "pose_source": dict(sources),
            "handle_source": dict(handle_sources), **extra}


def _handle_visibility(job: _Job, kept: list, nocs: np.ndarray, tables: _Tables,
                       sources: Counter[str]) -> list[int]:
    """Per kept instance: the NOCS annotation (``nocs_results``, matched as SPD does) when
    given, else 1 for non-mugs and :func:`estimate_handle_visible` for mugs."""
    ref = None
    if job.nocs_results is not None:
        try:
            ref = safe_pickle.load(job.nocs_results)
            ref_cls = np.asarray(ref["gt_class_ids"]).reshape(-1)
            ref_box = np.asarray(ref["gt_bboxes"]).reshape(-1, 4)
            ref_hv = np.asarray(ref["gt_handle_visibility"]).reshape(-1)
        except (PriorPoseError, KeyError, TypeError, ValueError):
            ref = None
    out, used = [], set()
    for _, cls_id, model_id, inst, _, box in kept:
        if ref is not None:
            match = next((j for j in range(len(ref_cls)) if int(ref_cls[j]) == cls_id
                          and np.abs(box - ref_box[j]).sum() <= BOX_MATCH_PX), None)
            if match is not None and match not in used:
                used.add(match)
                out.append(int(ref_hv[match]))
                sources["nocs_results"] += 1
                continue
        if NOCS_CATEGORIES[cls_id - 1] != "mug":
            out.append(1)
            sources["not a mug (1)"] += 1
            continue
        shift, s0, radius = tables.mugs[model_id]
        out.append(int(estimate_handle_visible(nocs[inst], shift, s0, radius)))
        sources["coord-map estimate" if ref is None else "coord-map estimate (no match)"] += 1
    return out


# ----------------------------------------------------------------------------- the run


@dataclass
class PrepareReport:
    """What :func:`prepare_nocs` did (``OUT/prepare_nocs.json``).

    Attributes:
        root, out: the release and the output folder.
        subsets: per subset: frames, labelled, rejected frames by reason (and examples),
            instances kept per category and dropped by reason, pose and handle-visibility
            sources, frames labelled by this run.
        models: per model set: models written per category, models skipped by reason.
        priors: per category: the prior file and the train models it was built from.
        missing_subsets: subsets of :data:`SUBSETS` not found under ``root``.
        seconds: wall time of this run.
        timings: wall time of this run's stages (models, priors, each subset's frames and
            its ms per frame labelled or rejected by this run).
    """

    root: str
    out: str
    subsets: dict[str, dict[str, Any]] = field(default_factory=dict)
    models: dict[str, dict[str, Any]] = field(default_factory=dict)
    priors: dict[str, dict[str, Any]] = field(default_factory=dict)
    missing_subsets: list[str] = field(default_factory=list)
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"format": _FORMAT, "root": self.root, "out": self.out, "subsets": self.subsets,
                "models": self.models, "priors": self.priors,
                "missing_subsets": self.missing_subsets, "seconds": round(self.seconds, 2),
                "timings": self.timings}

    def summary(self) -> str:
        """The printed summary: one block per subset, then models and priors."""
        lines = []
        for name, s in self.subsets.items():
            lines.append(f"{name}: {s['labelled']}/{s['frames']} frames labelled "
                         f"({s['labelled_this_run']} by this run), {s['instances']} instances "
                         f"{s['per_category']}")
            for reason, n in s["rejected"].items():
                lines.append(f"  frames skipped, {reason}: {n} (e.g. "
                             f"{s['rejected_examples'][reason][:2]})")
            for reason, n in s["instances_dropped"].items():
                lines.append(f"  instances dropped, {reason}: {n}")
            lines.append(f"  poses: {s['pose_source']}"
                         + (f"; handle visibility: {s['handle_visibility_source']}"
                            if s["handle_visibility_source"] else ""))
        for name in self.missing_subsets:
            lines.append(f"{name}: not found")
        for key, m in self.models.items():
            skipped = f", skipped {m['skipped']}" if m["skipped"] else ""
            lines.append(f"models {key}: {m['models']} {m['per_category']}{skipped}")
        built = {c: p["instances"] for c, p in self.priors.items() if p.get("file")}
        lines.append(f"priors (train models per category): {built}")
        return "\n".join(lines)


def _settings_check(log_dir: Path, settings: dict[str, Any]) -> None:
    path = log_dir / "settings.json"
    if path.is_file():
        old = json.loads(path.read_text())
        diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
        if diff:
            raise DatasetError(
                f"{log_dir.parent} was prepared with other settings ({', '.join(diff)}: "
                f"{[old.get(k) for k in diff]} vs {[settings.get(k) for k in diff]}); pass "
                f"another --out, or delete {log_dir} and the labels to start again")
        return
    log_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(".settings.json.tmp")
    tmp.write_text(json.dumps(settings, indent=2) + "\n")
    os.replace(tmp, path)


def _read_log(path: Path) -> dict[tuple[str, str], dict[str, Any]]:
    done: dict[tuple[str, str], dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
                done[(r["subset"], r["frame"])] = r
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # a line cut by a crash
    return done


def _frame_prefixes(folder: Path) -> list[Path]:
    return [c.parent / c.name[: -len("_color.png")] for c in sorted(folder.rglob("*_color.png"))]


def _find_nocs_results(root: Path, given: str | Path | None) -> Path | None:
    if given is not None:
        p = Path(given)
        if not p.is_dir():
            raise DatasetError(f"--nocs-results {p} is not a folder (expected SPD's "
                               "results/nocs_results with val/ and real_test/)")
        return p
    for cand in (root / "results" / "nocs_results", root.parent / "results" / "nocs_results"):
        if cand.is_dir():
            return cand
    return None


def _summarize_subset(records: Iterable[dict[str, Any]], n_frames: int, this_run: int
                      ) -> dict[str, Any]:
    rejected: Counter[str] = Counter()
    rej_ex: dict[str, list[str]] = {}
    dropped: Counter[str] = Counter()
    per_cat: Counter[str] = Counter()
    pose: Counter[str] = Counter()
    handle: Counter[str] = Counter()
    labelled = instances = 0
    for r in records:
        dropped.update(r.get("dropped", {}))
        if r["status"] == "rejected":
            rejected[r["reason"]] += 1
            ex = rej_ex.setdefault(r["reason"], [])
            if len(ex) < 5:
                ex.append(r["frame"] + (f" ({r['detail']})" if r.get("detail") else ""))
            continue
        labelled += 1
        instances += int(r.get("instances", 0))
        per_cat.update(r.get("per_category", {}))
        pose.update(r.get("pose_source", {}))
        handle.update(r.get("handle_source", {}))
    return {"frames": n_frames, "labelled": labelled, "labelled_this_run": this_run,
            "rejected": dict(rejected), "rejected_examples": rej_ex, "instances": instances,
            "per_category": dict(sorted(per_cat.items())), "instances_dropped": dict(dropped),
            "pose_source": dict(pose), "handle_visibility_source": dict(handle)}


def _existing_label(job: _Job, label: Path) -> dict[str, Any]:
    """The outcome of a frame whose label is already there (kept as it is)."""
    try:
        lab = safe_pickle.load(label)
        cls = [int(c) for c in np.asarray(lab["class_ids"]).reshape(-1)]
    except (PriorPoseError, KeyError, TypeError, ValueError) as e:
        return _rejected(job, "existing label unreadable", str(e))
    return {"subset": job.subset, "frame": job.name, "status": "written",
            "instances": len(cls), "existing_label": True,
            "per_category": dict(Counter(NOCS_CATEGORIES[c - 1] for c in cls
                                         if 1 <= c <= len(NOCS_CATEGORIES)))}


def _link_shared(root: Path, out: Path, composed_depth: bool = True) -> None:
    """The mirror's shared files: composed depths (unless not wanted), the mesh folders and
    camera/class tables."""
    if (composed_depth and (root / "camera_full_depths").is_dir()
            and not (out / "camera_full_depths").exists()):
        os.symlink((root / "camera_full_depths").resolve(), out / "camera_full_depths")
    for spec in SUBSETS.values():  # the meshes (visibility bins read them from OUT)
        src, dst = root / "obj_models" / spec.mesh_folder, out / "obj_models" / spec.mesh_folder
        if src.is_dir() and not dst.exists() and not dst.is_symlink():
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(src.resolve(), dst)
    for d in (root, root / "CAMERA", root / "Real", *(root / s for s in SUBSETS)):
        for name in ("intrinsics.json", "categories.json"):
            src = d / name
            dst = out / src.relative_to(root)
            if src.is_file() and not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.symlink(src.resolve(), dst)


def _real_scales(root: Path) -> dict[str, float]:
    """REAL model id -> ``||extents||`` (m) from every ``obj_models/real_*/<name>.txt`` (with or
    without its mesh), the known scale of SPD's REAL train PnP."""
    out = {}
    for s in SUBSETS.values():
        if s.source == "real":
            for txt in sorted((root / "obj_models" / s.mesh_folder).glob("*.txt")):
                out[txt.stem] = float(np.linalg.norm(_read_extents(str(txt))))
    return out


def _prepare_all_models(root: Path, out: Path, present: Sequence[str], pool: Any,
                        prior_points: int, prior_iterations: int, seed: int,
                        report: PrepareReport, progress: bool) -> str:
    """Model pickles, mug table and priors; returns the path of the frame workers' tables."""
    # the present subsets' model sets, and the train sets the priors are built from
    keys = list(dict.fromkeys(
        [SUBSETS[s].models for s in present]
        + [SUBSETS[s].models for s in ("CAMERA/train", "Real/train")
           if (root / "obj_models" / SUBSETS[s].mesh_folder).is_dir()]))
    skipped: dict[str, Counter[str]] = {}
    examples: dict[str, dict[str, list[str]]] = {}
    listed = _list_models(root, keys, skipped, examples)
    t0 = time.perf_counter()
    points, mug_meta = _prepare_models(root, out, listed, skipped, examples, pool, seed, report,
                                       progress)
    t1 = time.perf_counter()
    models = [m for ms in listed.values() for m in ms]
    _prepare_priors(out, points, {m.model_id: m.category for m in models}, prior_points,
                    prior_iterations, seed, report)
    report.timings.update(models_s=round(t1 - t0, 2), priors_s=round(time.perf_counter() - t1, 2))
    mugs = {}
    for mid, (shift, s0) in mug_meta.items():
        pts = next((points[k][mid] for k in points if mid in points[k]), None)
        if pts is not None:  # the body radius: max |z| of the re-centred points
            mugs[mid] = [np.asarray(shift, dtype=np.float64), float(s0),
                         float(np.abs(np.asarray(pts)[:, 2]).max())]
    path = out / _LOG_DIR / "tables.pkl"
    safe_pickle.dump({"sizes": {k: {mid: 2 * np.abs(p).max(0) for mid, p in v.items()}
                                for k, v in points.items()},
                      "mugs": mugs,
                      "real_scale": _real_scales(root)}, path)
    _TABLES.clear()
    return str(path)


def _prepare_frames(root: Path, out: Path, present: Sequence[str], pool: Any, tables: str,
                    nocs_dir: Path | None, mirror: bool, seed: int, limit: int | None,
                    report: PrepareReport, progress: bool) -> None:
    """Label the frames of each present subset not done yet; fills ``report.subsets``."""
    from tqdm import tqdm

    from priorpose.data.nocs_format import _guess_intrinsics

    log_path = out / _LOG_DIR / "frames.jsonl"
    done = _read_log(log_path)
    with open(log_path, "a") as log:
        for name in present:
            spec = SUBSETS[name]
            prefixes = _frame_prefixes(root / name)
            if limit is not None:
                prefixes = prefixes[:limit]
            records: list[dict[str, Any]] = []
            jobs: list[_Job] = []
            cams: dict[Path, Any] = {}
            for p in prefixes:
                frame_name = f"{p.parent.name}/{p.name}"
                out_prefix = out / p.relative_to(root)
                label = out_prefix.parent / f"{out_prefix.name}_label.pkl"
                prev = done.get((name, frame_name))
                if prev is not None and (prev["status"] == "rejected" or label.is_file()):
                    records.append(prev)
                    continue
                if p.parent not in cams:
                    cams[p.parent] = _guess_intrinsics(p.parent, root)
                cam = cams[p.parent]
                if cam is None:
                    raise DatasetError(f"unknown camera for {p.parent}: NOCS folders are "
                                       "named CAMERA/Real, or put an intrinsics.json there")
                folder, frame = p.parent.name, p.name
                gts = (root / "gts" / spec.gts / f"results_{spec.gts}_{folder}_{frame}.pkl"
                       if spec.gts else None)
                nr = (nocs_dir / spec.nocs_results / f"results_{spec.tag}_{folder}_{frame}.pkl"
                      if nocs_dir is not None and spec.nocs_results else None)
                job = _Job(str(p), str(out_prefix), name, frame_name,
                           (cam.fx, cam.fy, cam.cx, cam.cy),
                           str(gts) if gts is not None and gts.is_file() else None,
                           str(nr) if nr is not None and nr.is_file() else None,
                           mirror, int(seed), tables)
                if label.is_file():  # labelled before (by a run cut short, or by SPD)
                    rec = _existing_label(job, label)
                    log.write(json.dumps(rec) + "\n")
                    records.append(rec)
                    continue
                jobs.append(job)
            t0 = time.perf_counter()
            it = (pool.imap_unordered(_prepare_frame, jobs, chunksize=8) if pool
                  else map(_prepare_frame, jobs))
            this_run = 0
            for rec in tqdm(it, total=len(jobs), desc=f"prepare {name}", unit="frame",
                            disable=not progress):
                log.write(json.dumps(rec) + "\n")
                log.flush()
                records.append(rec)
                this_run += rec["status"] == "written"
            report.subsets[name] = _summarize_subset(records, len(prefixes), this_run)
            if jobs:
                dt = time.perf_counter() - t0
                report.timings[f"{name} frames_s"] = round(dt, 2)
                report.timings[f"{name} ms_per_frame"] = round(1000 * dt / len(jobs), 1)


def prepare_nocs(
    root: str | Path,
    out: str | Path | None = None,
    workers: int = 1,
    subsets: Sequence[str] | None = None,
    nocs_results: str | Path | None = None,
    prior_points: int = 1024,
    prior_iterations: int = 300,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = True,
    composed_depth: bool = True,
) -> PrepareReport:
    """Prepare the official NOCS release for training and evaluation (see the module doc).

    Args:
        root: the release root (``CAMERA/``, ``Real/``, ``obj_models/``, ``gts/``).
        out: where labels, model pickles, priors and the report go (default ``root``);
            another folder gets symbolic links to ``root``'s files of each labelled frame.
        workers: processes for the models and the frames.
        subsets: some of :data:`SUBSETS` (default: those present).
        nocs_results: SPD's ``results/nocs_results`` (NOCS's own results, which carry the
            mug handle visibility of the test frames); default ``root/results/nocs_results``
            or ``root/../results/nocs_results`` when there, else the handles are estimated.
        prior_points, prior_iterations: size and Adam steps of each category's mean shape.
        seed: seeds the model sampling, the RANSAC draws and the priors.
        limit: only the first N frames of each subset (a trial run).
        progress: progress bars.
        composed_depth: with ``out != root``, link ``camera_full_depths`` into ``out``, so
            that CAMERA frames are read with their composed depth (objects and background);
            False: ``out`` reads the CAMERA ``_depth.png`` (objects only), as SPD's training
            and evaluation do. The labels are the same either way (SPD's rules read
            ``_depth.png``).

    Raises:
        DatasetError: ``root`` has none of the subsets or no ``obj_models``, a subset name is
            not valid, or ``out`` was prepared with other settings.
    """
    t0 = time.perf_counter()
    root = Path(root)
    out_dir = Path(out) if out is not None else root
    if not root.is_dir():
        raise DatasetError(f"--root {root} is not a folder (the unpacked NOCS release)")
    names = list(subsets) if subsets else list(SUBSETS)
    bad = [s for s in names if s not in SUBSETS]
    if bad:
        raise DatasetError(f"subsets {bad} are not valid. Valid: {list(SUBSETS)}")
    present = [s for s in names if (root / s).is_dir()]
    report = PrepareReport(str(root), str(out_dir),
                           missing_subsets=[s for s in names if s not in present])
    if not present:
        raise DatasetError(f"{root} holds none of {names} (expected the NOCS release: "
                           "CAMERA/train, CAMERA/val, Real/train, Real/test)")
    if not (root / "obj_models").is_dir():
        raise DatasetError(f"{root}/obj_models is missing: unpack the NOCS obj_models.zip there "
                           "(the meshes give the model points, sizes and priors)")
    mirror = out_dir.resolve() != root.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    log_dir = out_dir / _LOG_DIR
    nocs_dir = _find_nocs_results(root, nocs_results)
    _settings_check(log_dir, {"format": _FORMAT, "seed": int(seed),
                              "nocs_results": str(nocs_dir) if nocs_dir else None,
                              "root": str(root.resolve())})
    if mirror:
        _link_shared(root, out_dir, composed_depth)

    pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        tables = _prepare_all_models(root, out_dir, present, pool, prior_points,
                                     prior_iterations, seed, report, progress)
        _prepare_frames(root, out_dir, present, pool, tables, nocs_dir, mirror, seed, limit,
                        report, progress)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    report.seconds = time.perf_counter() - t0
    path = out_dir / "prepare_nocs.json"
    tmp = path.with_name(".prepare_nocs.json.tmp")
    tmp.write_text(json.dumps(report.to_dict(), indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)
    return report


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
