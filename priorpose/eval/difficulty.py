"""Per-object difficulty attributes and robustness bins: visible fraction and camera distance.

Two attributes per ground-truth object (``ATTRIBUTES``):

- ``visibility``: :func:`visible_fraction`, the visible pixels of the object (its instance
  mask) over the pixels of its **in-image** unoccluded silhouette: the object's mesh rendered
  alone (no occluders, no table) at its ground-truth pose with the frame's camera. Pixels the
  image border cuts off count in neither, so truncation by the border is not occlusion.
- ``distance``: :func:`distance_m`, ``||t||`` (m), the camera centre to the object's NOCS
  origin (the tight-box centre), not the depth ``z``.

:func:`split_records` keeps, per bin, the GT objects whose attribute falls in the bin and the
predictions made from them, and :func:`evaluate_bins` scores each bin with
:func:`priorpose.eval.evaluate`. Conventions as ``docs/conventions.md``: camera frame x right,
y down, z forward, metres; ``p_cam = scale * R @ p_nocs + t``.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.core import NOCS_CATEGORIES
from priorpose.core.camera import CameraIntrinsics
from priorpose.errors import ConfigError, DatasetError, InvalidInputError
from priorpose.eval.protocol import EvalResult, evaluate
from priorpose.eval.records import EvalRecord

__all__ = [
    "ATTRIBUTES",
    "MESH_SUFFIXES",
    "Binning",
    "BinResult",
    "parse_bins",
    "render_silhouette",
    "visible_fraction",
    "distance_m",
    "mesh_file",
    "load_mesh",
    "object_attributes",
    "split_records",
    "evaluate_bins",
    "count_unbinned",
    "format_bins_table",
    "bins_dict",
]

#: The attribute names ``--bins NAME:EDGES`` accepts.
ATTRIBUTES: tuple[str, ...] = ("visibility", "distance")

#: Mesh file suffixes looked up in ``obj_models/meshes/``, in this order.
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".off", ".glb")

#: The bin table's columns (names of :data:`priorpose.eval.HEADLINE_METRICS`).
TABLE_METRICS: tuple[str, ...] = ("IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")

_PROCEDURAL_ID = re.compile(r"^(bottle|bowl|camera|can|laptop|mug)-(\d{6,})$")


# ----------------------------------------------------------------------------- attributes


@functools.lru_cache(maxsize=4)
def _pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    from priorpose.synth.render import pixel_rays

    rays = pixel_rays(intrinsics)
    rays.flags.writeable = False
    return rays


def render_silhouette(
    vertices: np.ndarray, triangles: np.ndarray, scale: float, R: np.ndarray, t: np.ndarray,
    intrinsics: CameraIntrinsics, nthreads: int = 1,
) -> np.ndarray:
    """The unoccluded in-image silhouette of a mesh at a pose, by Open3D raycasting.

    One ray per pixel centre along ``K^-1 (u, v, 1)`` (:func:`priorpose.synth.render.pixel_rays`,
    the renderer's rays); a pixel is in the silhouette when its ray hits the mesh.

    Args:
        vertices: ``(V, 3)`` mesh vertices in the NOCS canonical frame (NOCS units).
        triangles: ``(F, 3)`` vertex indices.
        scale: NOCS-to-metre factor (``||size||``).
        R: ``(3, 3)`` NOCS to camera rotation. t: ``(3,)`` m, camera frame.
        intrinsics: the camera.
        nthreads: Open3D raycasting threads (0 = all cores).

    Returns:
        ``(H, W)`` bool.
    """
    import open3d as o3d

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(triangles).reshape(-1, 3)
    H, W = intrinsics.height, intrinsics.width
    out = np.zeros((H, W), dtype=bool)
    if len(v) == 0 or len(f) == 0:
        return out
    p = float(scale) * v @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64)
    u0, v0, u1, v1 = 0, 0, W, H
    if np.all(p[:, 2] > 1e-6):  # all in front: cast only the projected bounding box's rays
        uv = intrinsics.project(p)
        u0, v0 = np.clip(np.floor(uv.min(0)).astype(int) - 1, 0, [W, H])
        u1, v1 = np.clip(np.ceil(uv.max(0)).astype(int) + 2, 0, [W, H])
        if u1 <= u0 or v1 <= v0:
            return out
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(p.astype(np.float32)),
                        o3d.core.Tensor(f.astype(np.uint32)))
    rays = np.ascontiguousarray(_pixel_rays(intrinsics)[v0:v1, u0:u1])
    hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    out[v0:v1, u0:u1] = np.isfinite(hit["t_hit"].numpy())
    return out


def visible_fraction(
    vertices: np.ndarray, triangles: np.ndarray, scale: float, R: np.ndarray, t: np.ndarray,
    intrinsics: CameraIntrinsics, visible: np.ndarray | int, nthreads: int = 1,
) -> float:
    """Visible pixels over the pixels of the unoccluded in-image silhouette, in ``[0, 1]``.

    The silhouette is :func:`render_silhouette` (the mesh alone at its pose, no occluders)
    counted within the image only, so an object cut by the image border but not occluded has
    fraction 1. The ratio is clipped to 1 (mask and mesh can disagree by a few pixels).

    Args:
        vertices, triangles, scale, R, t, intrinsics: as :func:`render_silhouette`.
        visible: the object's ``(H, W)`` bool instance mask, or its pixel count.
        nthreads: Open3D raycasting threads.

    Returns:
        The fraction; NaN when the silhouette has no pixel in the image.
    """
    n_vis = int(np.count_nonzero(visible)) if np.ndim(visible) else int(visible)
    n_sil = int(render_silhouette(vertices, triangles, scale, R, t, intrinsics, nthreads).sum())
    if n_sil == 0:
        return float("nan")
    return float(np.clip(n_vis / n_sil, 0.0, 1.0))


def distance_m(t: np.ndarray) -> float | np.ndarray:
    """Camera-to-object distance ``||t||`` (m) of ``(3,)`` (a float) or ``(K, 3)`` (``(K,)``)."""
    d = np.linalg.norm(np.asarray(t, dtype=np.float64), axis=-1)
    return float(d) if d.ndim == 0 else d


# ----------------------------------------------------------------------------- meshes


def mesh_file(models_dir: str | Path, model_id: str) -> Path | None:
    """The first ``models_dir/meshes/{model_id}{suffix}`` that exists (:data:`MESH_SUFFIXES`)."""
    for suffix in MESH_SUFFIXES:
        p = Path(models_dir) / "meshes" / f"{model_id}{suffix}"
        if p.is_file():
            return p
    return None


def _check_against_points(models_dir: Path | None, model_id: str, vertices: np.ndarray,
                          source: str, samples: np.ndarray | None = None) -> None:
    """Refuse a mesh that does not match the dataset's model points (wrong units or shape)."""
    if models_dir is None:
        return
    pts_file = models_dir / "points" / f"{model_id}.npy"
    if not pts_file.is_file():
        return
    pts = np.load(pts_file, allow_pickle=False)
    if samples is not None and samples.shape == pts.shape:
        ok = np.allclose(samples, pts, atol=1e-5)
    else:
        lo, hi = vertices.min(0), vertices.max(0)
        ok = bool(np.all(pts.min(0) >= lo - 0.02) and np.all(pts.max(0) <= hi + 0.02)
                  and np.allclose(hi - lo, pts.max(0) - pts.min(0), atol=0.05))
    if not ok:
        raise DatasetError(
            f"mesh of model {model_id!r} ({source}) does not match {pts_file}: the mesh must be "
            "in NOCS units, in the canonical frame of the model points"
        )


@functools.lru_cache(maxsize=512)
def _load_mesh_cached(models_dir: str | None, model_id: str) -> tuple[np.ndarray, np.ndarray]:
    mdir = None if models_dir is None else Path(models_dir)
    path = mesh_file(mdir, model_id) if mdir is not None else None
    if path is not None:
        from priorpose.synth.meshes.user import read_triangle_mesh

        mesh = read_triangle_mesh(path, DatasetError)
        verts, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
        _check_against_points(mdir, model_id, verts, str(path))
    else:
        m = _PROCEDURAL_ID.match(model_id)
        if m is None:
            where = (f"{mdir / 'meshes' / model_id}{{{','.join(MESH_SUFFIXES)}}}"
                     if mdir is not None else "an obj_models/meshes/ folder (none found)")
            raise DatasetError(
                f"no mesh for model {model_id!r}: expected {where} (NOCS units); only "
                "procedural SynthNOCS ids ('<category>-<seed>') can be regenerated"
            )
        from priorpose.synth.meshes import generate_instance, sample_surface

        inst = generate_instance(m.group(1), int(m.group(2)))
        verts = np.asarray(inst.mesh.vertices, np.float64)
        faces = np.asarray(inst.mesh.faces, np.int64)
        # write_frame stores sample_surface(instance, 1024, seed=0): identical if the generator is.
        _check_against_points(mdir, model_id, verts, "regenerated procedurally",
                              sample_surface(inst, 1024, seed=0))
    verts.flags.writeable = False
    faces.flags.writeable = False
    return verts, faces


def load_mesh(models_dir: str | Path | None, model_id: str) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64 NOCS units, triangles (F, 3) int64)`` of a dataset model.

    Looks for ``models_dir/meshes/{model_id}.{obj,ply,stl,off,glb}`` (read with trimesh, used as
    is: it must be in NOCS units); else a procedural SynthNOCS id (``"mug-900123"``) is
    regenerated with :func:`priorpose.synth.generate_instance` (``priorpose synth`` writes
    only model points). Either is checked against ``models_dir/points/{model_id}.npy`` when
    that exists. Cached per ``(models_dir, model_id)``; the arrays are read-only.

    Raises:
        DatasetError: no mesh file and not a procedural id (the message names the file looked
            for), an unreadable mesh, or a mesh that does not match the model points.
    """
    return _load_mesh_cached(None if models_dir is None else str(models_dir), str(model_id))


def object_attributes(
    nocs_frame: Any, objects: Sequence[Any], names: Sequence[str] = ATTRIBUTES, nthreads: int = 1,
) -> dict[str, np.ndarray]:
    """``{name: (K,) float64}`` attributes of ``objects`` of a read NOCS frame.

    Args:
        nocs_frame: a :class:`priorpose.data.nocs_format.NocsFrame` (instance mask, camera,
            and the frame's location, from which ``obj_models/`` is found as the reader does).
        objects: its :class:`~priorpose.data.nocs_format.NocsObject` s with poses.
        names: attributes to compute, from :data:`ATTRIBUTES`.
        nthreads: Open3D raycasting threads for ``visibility``.
    """
    from priorpose.data.nocs_format import _models_dir  # the reader's own obj_models lookup

    bad = [n for n in names if n not in ATTRIBUTES]
    if bad:
        raise ConfigError(f"attributes {bad} are not valid. Valid: {list(ATTRIBUTES)}")
    out: dict[str, np.ndarray] = {}
    if "distance" in names:
        out["distance"] = np.array([distance_m(o.translation) for o in objects], dtype=np.float64)
    if "visibility" in names:
        mdir = _models_dir(nocs_frame.ref.prefix)
        intr = nocs_frame.frame.intrinsics
        vis = []
        for o in objects:
            verts, faces = load_mesh(mdir, o.model_id)
            vis.append(visible_fraction(verts, faces, o.scale, o.rotation, o.translation, intr,
                                        nocs_frame.instance_mask == o.instance_id, nthreads))
        out["visibility"] = np.array(vis, dtype=np.float64)
    return out


# ----------------------------------------------------------------------------- bins


@dataclass(frozen=True)
class Binning:
    """Half-open bins ``[edges[i], edges[i+1])`` of one attribute.

    Attributes:
        name: one of :data:`ATTRIBUTES`.
        edges: ``(B+1,)`` strictly increasing edges (visible fraction, or metres).
    """

    name: str
    edges: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.name not in ATTRIBUTES:
            raise ConfigError(f"bin attribute {self.name!r} is not valid. Valid: {list(ATTRIBUTES)}")
        e = tuple(float(x) for x in self.edges)
        if len(e) < 2 or not all(math.isfinite(x) for x in e) or any(b <= a for a, b in zip(e, e[1:])):
            raise ConfigError(f"bin edges {list(self.edges)} of {self.name!r} must be at least two "
                              "finite, strictly increasing numbers")
        object.__setattr__(self, "edges", e)

    @property
    def labels(self) -> list[str]:
        """``["[0, 0.4)", ...]``, one per bin."""
        return [f"[{a:g}, {b:g})" for a, b in zip(self.edges, self.edges[1:])]

    def assign(self, values: np.ndarray) -> np.ndarray:
        """``(K,)`` int bin index of each value; -1 outside every bin or NaN."""
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        idx = np.searchsorted(np.asarray(self.edges), v, side="right") - 1
        idx[(idx >= len(self.edges) - 1) | ~np.isfinite(v)] = -1
        return idx.astype(np.int64)


def parse_bins(spec: str) -> Binning:
    """``"visibility:0,0.4,0.7,1.01"`` -> :class:`Binning`.

    Raises:
        ConfigError: not ``NAME:EDGES``, an unknown name (the valid ones are listed), or edges
            that are not numbers in strictly increasing order.
    """
    name, sep, rest = str(spec).partition(":")
    name = name.strip()
    if not sep or name not in ATTRIBUTES:
        raise ConfigError(f"--bins {spec!r} is not valid: expected NAME:EDGES with NAME one of "
                          f"{list(ATTRIBUTES)}, e.g. 'visibility:0,0.4,0.7,1.01' or "
                          "'distance:0,0.6,0.8,10'")
    try:
        edges = tuple(float(x) for x in rest.split(","))
    except ValueError:
        raise ConfigError(f"--bins {spec!r}: edges must be comma-separated numbers, got "
                          f"{rest!r}") from None
    return Binning(name, edges)


def split_records(
    records: Sequence[EvalRecord], values: Sequence[np.ndarray], binning: Binning,
    pred_gt_index: Sequence[np.ndarray] | None = None,
) -> list[list[EvalRecord]]:
    """Per bin, the records restricted to the GT objects in that bin and their predictions.

    Args:
        records: one record per image.
        values: per record, ``(K,)`` attribute of each GT object (NaN: in no bin).
        binning: the bins.
        pred_gt_index: per record, ``(P,)`` index of the GT object each prediction was made
            from (-1: none; such predictions are in no bin). None: prediction ``k`` comes from
            GT ``k`` (``priorpose eval --data`` predicts one pose per GT mask, in order), which
            needs ``P == K``.

    Returns:
        ``B`` lists (one per bin) of one record per input record, in input order (a record
        may be empty). Every GT object and prediction is in at most one bin.
    """
    if len(values) != len(records) or (pred_gt_index is not None and len(pred_gt_index) != len(records)):
        raise InvalidInputError(f"{len(records)} records need as many attribute arrays and "
                                "pred_gt_index arrays")
    n_bins = len(binning.edges) - 1
    out: list[list[EvalRecord]] = [[] for _ in range(n_bins)]
    for i, rec in enumerate(records):
        k, p = len(rec.gt_class_ids), len(rec.pred_class_ids)
        v = np.asarray(values[i], dtype=np.float64).reshape(-1)
        if len(v) != k:
            raise InvalidInputError(f"record {rec.image_id!r}: {k} GT objects, {len(v)} attribute values")
        if pred_gt_index is None:
            if p != k:
                raise InvalidInputError(
                    f"record {rec.image_id!r}: {p} predictions for {k} GT objects; pass "
                    "pred_gt_index when predictions are not one per GT object in order")
            src = np.arange(k)
        else:
            src = np.asarray(pred_gt_index[i], dtype=np.int64).reshape(-1)
            if len(src) != p or np.any(src >= k) or np.any(src < -1):
                raise InvalidInputError(f"record {rec.image_id!r}: pred_gt_index {src.tolist()} "
                                        f"does not fit {p} predictions and {k} GT objects")
        gt_bin = binning.assign(v)
        pred_bin = np.where(src >= 0, gt_bin[np.maximum(src, 0)] if k else -1, -1)
        for b in range(n_bins):
            g, q = np.nonzero(gt_bin == b)[0], np.nonzero(pred_bin == b)[0]
            out[b].append(EvalRecord(
                rec.image_id, rec.gt_class_ids[g], rec.gt_sRT[g], rec.gt_scales[g],
                rec.gt_handle_visible[g], rec.pred_class_ids[q], rec.pred_sRT[q],
                rec.pred_scales[q], rec.pred_scores[q]))
    return out


@dataclass(frozen=True, eq=False)
class BinResult:
    """The evaluation of one bin.

    Attributes:
        label: ``"[lo, hi)"``. lo, hi: the edges.
        n_gt: GT objects in the bin. n_pred: predictions in the bin.
        result: :func:`priorpose.eval.evaluate` of the bin's records.
    """

    label: str
    lo: float
    hi: float
    n_gt: int
    n_pred: int
    result: EvalResult

    def present_mean(self) -> dict[str, float | None]:
        """Headline mAP (%) averaged over the classes with GT in the bin (None if none):
        :meth:`EvalResult.present_mean`, since the official mean would count a class absent
        from the bin as AP 0."""
        return self.result.present_mean()


def evaluate_bins(
    records: Sequence[EvalRecord], values: Sequence[np.ndarray], binning: Binning,
    pred_gt_index: Sequence[np.ndarray] | None = None, iou: str = "official",
    categories: Sequence[str] = NOCS_CATEGORIES,
) -> list[BinResult]:
    """:func:`split_records` then :func:`priorpose.eval.evaluate` of each bin (class ids in
    the class table ``categories``)."""
    out = []
    for b, recs in enumerate(split_records(records, values, binning, pred_gt_index)):
        n_gt = sum(len(r.gt_class_ids) for r in recs)
        n_pred = sum(len(r.pred_class_ids) for r in recs)
        out.append(BinResult(binning.labels[b], binning.edges[b], binning.edges[b + 1], n_gt,
                             n_pred, evaluate(recs, iou=iou,  # type: ignore[arg-type]
                                                     categories=categories)))
    return out


def count_unbinned(values: Sequence[np.ndarray], binning: Binning) -> int:
    """GT objects whose value is NaN or outside every bin."""
    return int(sum(np.count_nonzero(binning.assign(v) < 0) for v in values))


def format_bins_table(binning: Binning, results: Sequence[BinResult], n_unbinned: int = 0) -> str:
    """A fixed-width table: bin, objects, and mAP (%) averaged over the classes present."""
    unit = " (visible fraction)" if binning.name == "visibility" else " (||t||, m)"
    variant = results[0].result.iou_variant if results else "official"
    head = f"{'bin':<16}{'n_gt':>6}" + "".join(f"{n:>10}" for n in TABLE_METRICS)
    lines = [f"by {binning.name}{unit}: mAP (%), 3D IoU {variant}, mean over the classes present",
             head, "-" * len(head)]
    for r in results:
        m = r.present_mean()
        cells = "".join("       n/a" if m[n] is None else f"{m[n]:>10.1f}" for n in TABLE_METRICS)
        lines.append(f"{r.label:<16}{r.n_gt:>6}{cells}")
    if n_unbinned:
        lines.append(f"({n_unbinned} objects outside every bin or without a value)")
    return "\n".join(lines)


def bins_dict(binning: Binning, results: Sequence[BinResult], n_unbinned: int = 0) -> dict:
    """JSON-ready: edges, and per bin counts, the class-present mean, and the per-class table."""

    def num(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else round(float(x), 6)

    return {
        "attribute": binning.name,
        "edges": list(binning.edges),
        "n_unbinned": n_unbinned,
        "bins": [{
            "range": r.label, "lo": r.lo, "hi": r.hi, "n_gt": r.n_gt, "n_pred": r.n_pred,
            "iou_variant": r.result.iou_variant,
            "mAP_present_classes": {k: num(v) for k, v in r.present_mean().items()},
            "mAP_official_mean": {k: num(v) for k, v in r.result.headline().items()},
            "n_gt_per_class": dict(r.result.n_gt),
            "per_class": {c: {k: num(v) for k, v in m.items()}
                          for c, m in r.result.per_class().items() if r.result.n_gt.get(c, 0)},
        } for r in results],
    }
