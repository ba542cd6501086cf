"""A tiny NOCS release written as the official files are (for the ``prepare nocs`` tests).

Layout, formats and dtypes as released by NOCS (``CAMERA``, ``Real``, ``obj_models``, ``gts``)
and as SPD's evaluation download holds them (``results/{mrcnn,nocs}_results``):

- colour: 8-bit RGB PNG; coord: 8-bit RGB PNG, ``(nocs + 0.5) * 255`` with z flipped, black off
  objects; mask: 8-bit ids, 255 background (CAMERA 3-channel, REAL single-channel);
- CAMERA depth: 3-channel 8-bit, ``G * 256 + R`` mm (OpenCV BGR channels 1, 2), only the
  rendered objects, 32001 elsewhere; ``camera_full_depths/.../XXXX_composed.png``: uint16 mm
  with the background; REAL depth: uint16 mm;
- meta: ``inst cls synset model`` (CAMERA) / ``inst cls model`` (REAL), class 0 distractors;
- CAMERA meshes: ``obj_models/{train,val}/<synset>/<id>/model.obj`` with z flipped against the
  coord maps, ``bbox.txt``; REAL meshes: ``obj_models/real_*/<name>.obj`` in metres and
  ``<name>.txt`` extents (m);
- ``gts/{val,real_test}/results_*.pkl``: ``{"image_path", "gt_RTs"}`` only, instances in NOCS's
  order (sorted mask ids of category objects); SPD's ``mrcnn_results`` (``class_ids, rois,
  scores, masks``) and ``nocs_results`` (``gt_class_ids, gt_bboxes, gt_RTs,
  gt_handle_visibility``, ``pred_*``);
- every pickle as numpy 1.x wrote it (protocol 2, ``numpy.core`` globals).

Objects are procedural meshes rendered at 160x120 (the cameras scaled by 1/4, in an
``intrinsics.json`` per source) with exact depth, so the true poses are known.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image

from priorpose.core import CameraIntrinsics
from priorpose.core.prior import NOCS_CATEGORIES
from priorpose.data.nocs_format import encode_nocs_map
from priorpose.geometry.rotations import rotation_about_axis

SYNSETS = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
           "laptop": "03642806", "mug": "03797390"}


def scaled(cam: CameraIntrinsics, k: int) -> CameraIntrinsics:
    """``cam`` for an image ``k`` times smaller (pixel centres kept)."""
    return CameraIntrinsics(cam.fx / k, cam.fy / k, (cam.cx + 0.5) / k - 0.5,
                            (cam.cy + 0.5) / k - 0.5, cam.width // k, cam.height // k)


CAMERA_CAM = scaled(CameraIntrinsics.camera25(), 4)
REAL_CAM = scaled(CameraIntrinsics.real275(), 4)
# canonical (x, y, z) -> world (x, -z, y): y up becomes the table's z up
_UPRIGHT = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
MISSING = 32001


def np1_pickle(obj) -> bytes:
    """``obj`` pickled as numpy 1.x and Python 3 wrote it (``numpy.core`` module names)."""
    return pickle.dumps(obj, protocol=2).replace(b"numpy._core", b"numpy.core")


@dataclass
class TrueObject:
    instance_id: int
    category: str
    model_id: str
    R: np.ndarray  # NOCS (original, box-centred frame) to camera
    t: np.ndarray
    scale: float  # m per NOCS unit
    handle_visible: bool
    valid_pixels: int


@dataclass
class Release:
    root: Path
    frames: dict[str, dict[str, list[TrueObject]]] = field(default_factory=dict)
    mugs_nocs_frame: dict[str, np.ndarray] = field(default_factory=dict)


def _instances(seed: int):
    from priorpose.synth import generate_instance

    return {c: generate_instance(c, seed + k) for k, c in enumerate(NOCS_CATEGORIES)}


def _write_models(root: Path, release: Release) -> dict[str, dict]:
    """Meshes of four model sets; returns set -> category -> (model id, instance, metric size)."""
    sets: dict[str, dict] = {}
    rng = np.random.default_rng(3)
    for key, seed in (("train", 100), ("val", 200), ("real_train", 300), ("real_test", 400)):
        sets[key] = {}
        for cat, inst in _instances(seed).items():
            v = np.asarray(inst.mesh.vertices, dtype=np.float64)
            faces = np.asarray(inst.mesh.faces)
            size = np.asarray(inst.mesh.extents) * rng.uniform(0.2, 0.3)  # metric extents (m)
            if key in ("train", "val"):
                mid = f"{key}{cat}{seed:04d}"
                d = root / "obj_models" / key / SYNSETS[cat] / mid
                _write_obj(d / "model.obj", v * [1.0, 1.0, -1.0], faces)  # z flipped, as NOCS
                hi, lo = (v * [1, 1, -1]).max(0), (v * [1, 1, -1]).min(0)
                np.savetxt(d / "bbox.txt", np.stack([hi, lo]))
            else:
                mid = f"{cat}_{key}_{seed}_norm"
                d = root / "obj_models" / key
                s = float(np.linalg.norm(size))
                _write_obj(d / f"{mid}.obj", v * s, faces)  # metres
                np.savetxt(d / f"{mid}.txt", np.asarray(inst.mesh.extents) * s)
                size = np.asarray(inst.mesh.extents) * s
            sets[key][cat] = (mid, inst, size)
            if cat == "mug":
                release.mugs_nocs_frame[mid] = v
    # a distractor synset and an unrelated REAL file: neither is a model to sample
    _write_obj(root / "obj_models" / "train" / "02954340" / "d0" / "model.obj",
               np.eye(3), np.array([[0, 1, 2]]))
    return sets


def _write_obj(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# tiny test mesh", "mtllib model.mtl"] + [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def _scene(seed: int, cam: CameraIntrinsics, objs: list[tuple[str, object, np.ndarray, str]],
           handle: str = "visible"):
    """Objects upright on a table in a row, a box distractor behind; ``handle``: a mug's
    handle towards the camera or away from it."""
    from priorpose.synth import sample_scene
    from priorpose.synth.scene import SceneObject, _distractor

    base = sample_scene(seed, cam, n_objects=1, user_meshes=[objs[0][1]], n_distractors=0)
    T_wc = base.T_world_from_cam
    R_cw, t_cw = T_wc[:3, :3].T, -T_wc[:3, :3].T @ T_wc[:3, 3]
    rng = np.random.default_rng(seed)
    placed = []
    xs = np.linspace(-0.14, 0.14, len(objs))
    for k, (cat, inst, size, _) in enumerate(objs):
        xy = np.array([xs[k], 0.03 * (-1) ** k])
        to_cam = T_wc[:2, 3] - xy
        yaw = float(np.arctan2(to_cam[1], to_cam[0])) if cat == "mug" else rng.uniform(0, 6.28)
        if cat == "mug" and handle != "visible":
            yaw += np.pi
        R = R_cw @ rotation_about_axis("z", yaw) @ _UPRIGHT
        t = R_cw @ np.array([xy[0], xy[1], size[1] / 2]) + t_cw
        placed.append(SceneObject(cat, inst, R, t, np.asarray(size), np.array([0.7, 0.4, 0.2]),
                                  {"kind": "plain"}))
    d = _distractor(rng, 0)
    placed.append(SceneObject("distractor", d, R_cw @ _UPRIGHT,
                              R_cw @ np.array([0.0, -0.16, 0.05]) + t_cw, np.array([.08, .1, .08]),
                              np.array([0.3, 0.3, 0.3]), {"kind": "plain"}, True))
    return replace(base, objects=placed)


def _write_frame(root: Path, subset: str, name: str, rendered, models_of: list[str],
                 camera: bool, release: Release, *, meta_extra: str = "", drop_depth: int = 0,
                 gts: bool = True, detections: bool = True, nocs_results: bool = False,
                 missing: str = "", cover: bool = False, stray: bool = False) -> None:
    folder, stem = name.split("/")
    d = root / subset / folder
    d.mkdir(parents=True, exist_ok=True)
    mask = rendered.instance_mask.copy()
    depth_m = rendered.depth_clean.copy()
    objs = [o for o in rendered.objects]
    if drop_depth:  # a real sensor's holes: object `drop_depth` keeps only 30 depth pixels
        ys, xs = np.nonzero(mask == drop_depth)
        depth_m[ys[30:], xs[30:]] = 0
    if cover:  # a rendering error: one object's mask spans the image
        mask[5:-5, 2:-2] = 1
    if stray:  # a masked instance id that meta.txt does not list
        ys, xs = np.nonzero(mask == 255)
        mask[ys[:12], xs[:12]] = 20
    mm = np.rint(depth_m * 1000).astype(np.uint32)
    Image.fromarray(rendered.frame.color).save(d / f"{stem}_color.png")
    if camera:
        fg = np.where(mask != 255, mm, MISSING)  # CAMERA depth: the synthetic objects only
        enc = np.zeros(mm.shape + (3,), np.uint8)
        enc[..., 0], enc[..., 1] = fg % 256, fg // 256  # RGB: R low byte, G high byte
        Image.fromarray(enc).save(d / f"{stem}_depth.png")
        comp = root / "camera_full_depths" / subset.split("/")[1] / folder
        comp.mkdir(parents=True, exist_ok=True)
        Image.fromarray(mm.astype(np.uint16)).save(comp / f"{stem}_composed.png")
        Image.fromarray(np.repeat(mask[..., None], 3, 2)).save(d / f"{stem}_mask.png")
    else:
        Image.fromarray(mm.astype(np.uint16)).save(d / f"{stem}_depth.png")
        Image.fromarray(mask).save(d / f"{stem}_mask.png")
    if missing != "coord.png":
        Image.fromarray(encode_nocs_map(rendered.nocs_map)).save(d / f"{stem}_coord.png")
    lines = []
    for o, mid in zip(objs, models_of):
        cls = 0 if o.is_distractor else NOCS_CATEGORIES.index(o.category) + 1
        syn = "02954340" if o.is_distractor else SYNSETS[o.category]
        lines.append(f"{o.instance_id} {cls} {syn} {mid}" if camera else
                     f"{o.instance_id} {cls} {mid}")
    (d / f"{stem}_meta.txt").write_text("\n".join(lines) + "\n" + meta_extra)
    truth = []
    for o, mid in zip(objs, models_of):
        if o.is_distractor:
            continue
        valid = int(((mask == o.instance_id) & (depth_m > 0)).sum())
        truth.append(TrueObject(o.instance_id, o.category, mid, np.asarray(o.rotation),
                                np.asarray(o.translation), float(o.scale), bool(o.handle_visible),
                                valid))
    release.frames.setdefault(subset, {})[name] = truth
    # NOCS's order: sorted ids of the masked category objects
    order = sorted((o for o in truth if (mask == o.instance_id).any()), key=lambda o: o.instance_id)
    RTs = np.tile(np.eye(4), (len(order), 1, 1))
    for k, o in enumerate(order):
        RTs[k, :3, :3], RTs[k, :3, 3] = o.scale * o.R, o.t
    tag, gts_dir = ("val", "val") if camera else ("test", "real_test")
    if gts:
        g = root / "gts" / gts_dir
        g.mkdir(parents=True, exist_ok=True)
        (g / f"results_{gts_dir}_{folder}_{stem}.pkl").write_bytes(np1_pickle(
            {"image_path": f"data/{gts_dir}/{folder}/{stem}", "gt_RTs": RTs}))
    boxes = []
    for o in order:
        ys, xs = np.nonzero(mask == o.instance_id)
        boxes.append([ys.min(), xs.min(), ys.max() + 1, xs.max() + 1])
    boxes = np.array(boxes, dtype=np.int32).reshape(-1, 4)
    cls = np.array([NOCS_CATEGORIES.index(o.category) + 1 for o in order], dtype=np.int64)
    if detections:  # Mask R-CNN: every object found, plus a distractor taken for a can
        dis = next(o for o in objs if o.is_distractor)
        m = np.stack([mask == o.instance_id for o in order] + [mask == dis.instance_id], -1)
        r = root / "results" / "mrcnn_results" / gts_dir
        r.mkdir(parents=True, exist_ok=True)
        (r / f"results_{tag}_{folder}_{stem}.pkl").write_bytes(np1_pickle({
            "class_ids": np.array([*cls, 4], dtype=np.int32),
            "rois": np.vstack([boxes, np.zeros((1, 4), np.int32)]).astype(np.int32),
            "scores": np.linspace(0.99, 0.3, len(order) + 1).astype(np.float32),
            "masks": m}))
    if nocs_results:
        r = root / "results" / "nocs_results" / gts_dir
        r.mkdir(parents=True, exist_ok=True)
        (r / f"results_{tag}_{folder}_{stem}.pkl").write_bytes(np1_pickle({
            "gt_class_ids": cls, "gt_bboxes": boxes, "gt_RTs": RTs,
            "gt_scales": np.ones((len(order), 3)),
            "gt_handle_visibility": np.array([int(o.handle_visible or o.category != "mug")
                                              for o in order]),
            "pred_class_ids": cls, "pred_bboxes": boxes, "pred_RTs": RTs,
            "pred_scores": np.ones(len(order), np.float32), "pred_scales": np.ones((len(order), 3))}))


def write_release(root: Path, scale: int = 4, repeat: int = 0) -> Release:
    """The tiny release in ``root``; returns the true poses per subset and frame.

    Frames (and what the preparation must do with them):

    - ``CAMERA/train``: ``00000/0000``, ``00000/0001`` (labelled by the coord-map fit; the
      first has a meta line whose instance is not in the mask), ``00000/0002`` (no coord map:
      skipped), ``00001/0000`` (an object covers the image: skipped);
    - ``Real/train``: ``scene_1/0000``, ``scene_1/0001`` (PnP; the second has a masked id that
      meta.txt does not list);
    - ``CAMERA/val``: ``00000/0000`` (gts, a mug with its handle away), ``00000/0001`` (no gts
      file: the coord-map fit);
    - ``Real/test``: ``scene_1/0000`` (gts, NOCS results with the handle visibility, one
      object with 30 depth pixels: not labelled), ``scene_1/0001`` (gts).

    ``scale``: images ``640/scale x 480/scale`` (1: the release's size); ``repeat``: that many
    more plain frames per subset (other seeds), for timing the preparation.
    """
    from priorpose.synth import render_scene

    release = Release(Path(root))
    sets = _write_models(root, release)
    cam_c, cam_r = scaled(CameraIntrinsics.camera25(), scale), scaled(CameraIntrinsics.real275(),
                                                                      scale)
    cam_c.save(_mk(root / "CAMERA") / "intrinsics.json")
    cam_r.save(_mk(root / "Real") / "intrinsics.json")

    def frame(subset, name, seed, cats, key, handle="visible", **kw):
        objs = [(c, sets[key][c][1], sets[key][c][2], sets[key][c][0]) for c in cats]
        cam = cam_c if subset.startswith("CAMERA") else cam_r
        rendered = render_scene(_scene(seed, cam, objs, handle), None, nthreads=1)
        _write_frame(root, subset, name, rendered, [o[3] for o in objs] + ["box_distractor"],
                     subset.startswith("CAMERA"), release, **kw)

    train = {"gts": False, "detections": False}
    frame("CAMERA/train", "00000/0000", 1, ["mug", "bowl", "laptop"], "train",
          meta_extra="7 4 02946921 trainmissing0000\n", **train)
    frame("CAMERA/train", "00000/0001", 2, ["bottle", "can", "camera"], "train", **train)
    frame("CAMERA/train", "00000/0002", 3, ["mug", "can"], "train", missing="coord.png", **train)
    frame("CAMERA/train", "00001/0000", 4, ["bowl", "laptop"], "train", cover=True, **train)
    frame("Real/train", "scene_1/0000", 5, ["mug", "camera", "bottle"], "real_train", **train)
    frame("Real/train", "scene_1/0001", 6, ["bowl", "can", "laptop"], "real_train", stray=True,
          **train)
    frame("CAMERA/val", "00000/0000", 7, ["mug", "can", "laptop"], "val", handle="away")
    frame("CAMERA/val", "00000/0001", 8, ["bowl", "bottle", "mug"], "val", gts=False)
    frame("Real/test", "scene_1/0000", 9, ["mug", "bottle", "camera", "can"], "real_test",
          drop_depth=2, nocs_results=True)
    frame("Real/test", "scene_1/0001", 10, ["laptop", "bowl", "bottle", "mug"], "real_test",
          handle="away")
    cats = list(NOCS_CATEGORIES)
    for r in range(repeat):
        pick = [cats[(r + k) % 6] for k in range(3)]
        folder, scene = f"{r + 10:05d}", f"scene_{r + 10}"
        frame("CAMERA/train", f"{folder}/0000", 100 + r, pick, "train", **train)
        frame("Real/train", f"{scene}/0000", 200 + r, pick, "real_train", **train)
        frame("CAMERA/val", f"{folder}/0000", 300 + r, pick, "val")
        frame("Real/test", f"{scene}/0000", 400 + r, pick, "real_test")
    return release


def _mk(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


if __name__ == "__main__":  # a bigger release, for timing `priorpose prepare nocs`
    import argparse

    ap = argparse.ArgumentParser(description="write a small NOCS release in the official layout")
    ap.add_argument("root", type=Path)
    ap.add_argument("--scale", type=int, default=1, help="images 640/scale x 480/scale")
    ap.add_argument("--repeat", type=int, default=20, help="more frames per subset")
    a = ap.parse_args()
    write_release(a.root, a.scale, a.repeat)
