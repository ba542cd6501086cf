"""SynthNOCS-C: how each estimator degrades under corrupted inputs (``priorpose bench
robustness``).

The frames are the first ``frames`` frames of the SynthNOCS test split, exactly the files
``priorpose synth --out D --split test`` writes (rendered by the same generator, redraw rule
included, and read back from those files), with the ground-truth masks and categories as the
detections (the NOCS protocol's "GT masks" setting, as ``priorpose eval --data`` runs). Each
estimator preset runs on the clean frames (the reference) and on every corruption at each
severity; the metrics are ``priorpose eval``'s headline: official-IoU mAP (%), the mean over
the six NOCS classes (:func:`priorpose.eval.evaluate`, records built by
:func:`priorpose.eval.runner.frame_record`), and the *drop* of a corrupted row is clean minus
corrupted (points; positive is worse).

Corruptions (:data:`CORRUPTIONS`, the one table; severities 1 / 2 / 3):

=============  ======  =====================================================================
name           family  severities 1 / 2 / 3
=============  ======  =====================================================================
active-stereo  depth   the ``active-stereo`` sensor model (RealSense D435-like) re-rendering
                       the scene: preset ``d435`` / ambient infrared 60, projector power 60,
                       read noise 2 / ambient 120, projector power 35, read noise 3 (8-bit
                       grey levels; the preset has 25, 90, 1)
tof            depth   the ``tof`` sensor model (Azure Kinect-like): preset ``azure-kinect``
                       (sigma 1.5 mm at the reference return, multipath 1) / sigma 4 mm,
                       multipath 2 / sigma 8 mm, multipath 3. Its 0.5 m minimum range leaves
                       the nearest objects without depth at every severity.
holes          depth   missing-depth blobs (white noise smoothed with a Gaussian of 6 px,
                       thresholded) over 5 / 15 / 30 % of the valid pixels
scale          depth   depth-scale bias: valid depth x (1 + b), b = 0.5 / 1 / 2 %
quantisation   depth   disparity-like steps: 1/z rounded to multiples of q / 1000 m^-1, so the
                       depth step is q z^2 mm (z in m), q = 2 / 4 / 8 (mm at 1 m; 0.5 / 1 / 2
                       mm at 0.5 m)
exposure       colour  +-0.5 / 1 / 1.5 stops in linear light (gamma 2.2), the sign drawn per
                       frame, clipped at white
gamma          colour  tone curve 255 (c / 255)^g, g = 1.4 / 1.8 / 2.5 or its inverse (drawn
                       per frame)
white-balance  colour  linear-light gains (1 + w, 1, 1 - w) on (R, G, B), warm or cool (drawn
                       per frame), w = 0.15 / 0.3 / 0.5
blur           colour  Gaussian blur, sigma 1 / 2 / 4 px
jpeg           colour  JPEG compression (PIL), quality 30 / 15 / 5
dilate         masks   every mask dilated by 2 / 4 / 8 px (``priorpose eval --mask-perturb
                       dilate:N``)
erode          masks   every mask eroded by 2 / 4 / 8 px (``--mask-perturb erode:N``)
jitter         masks   Mask R-CNN-like: the mask's box resampled to a 28 / 28 / 14 cells square
                       grid and back (area average, bilinear, threshold 0.5), then its
                       boundary moved by a smooth random field (Gaussian, correlation 6 px) of
                       std 1 / 2 / 4 px
=============  ======  =====================================================================

Every depth, clean or corrupted, is stored as the dataset stores it (uint16 millimetres) before
an estimator sees it. The sensor corruptions render each frame's scene (the clean frame's, after
its redraws) with the sensor model (:func:`priorpose.synth.render_scene`): the colour, masks and
ground truth are those of the clean frame, only the depth changes. The other corruptions change
the clean frame with a generator seeded by ``(seed, crc32(name), severity, frame index)``, so a
subset of the corruptions gives the same numbers as the full run, and the same seed the same
numbers. Depth corruptions are computed once per frame and severity and shared by every preset.
"""

from __future__ import annotations

import datetime
import io
import json
import math
import shlex
import sys
import tempfile
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.core.frame import RGBDFrame
from priorpose.errors import ConfigError, DatasetError, InvalidInputError, UnknownNameError
from priorpose.eval.provenance import git_state, machine_info, versions

__all__ = ["Corruption", "CORRUPTIONS", "FAMILIES", "METRICS", "DEFAULT_FRAMES", "BenchFrame",
           "select_corruptions", "merge_robustness", "corrupt_depth", "corrupt_colour", "corrupt_mask",
           "load_test_frames", "condition_inputs", "run_robustness", "plot_heatmap",
           "write_robustness", "corruption_table_markdown", "format_summary", "machine_info"]

#: The corruption families, in the order of the table and the heat map.
FAMILIES: tuple[str, ...] = ("depth", "colour", "masks")

#: Test frames by default: about 100 objects; the whole table with the three presets
#: ``priorpose,default,geometric`` then takes about half an hour on a 2-core CPU.
DEFAULT_FRAMES = 30

#: The headline metrics reported (keys of :data:`priorpose.eval.protocol.HEADLINE_METRICS`).
METRICS: tuple[str, ...] = ("IoU50", "IoU75", "5deg2cm", "10deg2cm", "10deg5cm")

#: The metric of the heat map.
HEATMAP_METRIC = "5deg2cm"

#: Correlation length (px, Gaussian sigma) of the hole field and of the mask-boundary field.
_HOLE_SIGMA_PX = 6.0
_JITTER_SIGMA_PX = 6.0
#: The display gamma of the linear-light colour corruptions.
_GAMMA = 2.2


@dataclass(frozen=True)
class Corruption:
    """One row of the corruption table.

    Attributes:
        name: the name ``--corruptions`` takes.
        family: ``depth``, ``colour`` or ``masks``.
        what: what it does, with the units of its parameters.
        severities: the parameters of severities 1, 2 and 3.
    """

    name: str
    family: str
    what: str
    severities: tuple[Mapping[str, Any], Mapping[str, Any], Mapping[str, Any]]


def _table(*rows: Corruption) -> dict[str, Corruption]:
    return {r.name: r for r in rows}


#: The corruption table (the module docstring says the same in words).
CORRUPTIONS: dict[str, Corruption] = _table(
    Corruption("active-stereo", "depth",
               "the active-stereo sensor model (RealSense D435-like) re-rendering the scene; "
               "ambient, projector_power, read_noise in 8-bit grey levels",
               ({"preset": "d435"},
                {"preset": "d435", "ambient": 60.0, "projector_power": 60.0, "read_noise": 2.0},
                {"preset": "d435", "ambient": 120.0, "projector_power": 35.0,
                 "read_noise": 3.0})),
    Corruption("tof", "depth",
               "the time-of-flight sensor model (Azure Kinect-like) re-rendering the scene; "
               "sigma_m: range noise (m) at the reference return, multipath: one-bounce "
               "light scale; nothing nearer than 0.5 m",
               ({"preset": "azure-kinect"},
                {"preset": "azure-kinect", "sigma_m": 0.004, "multipath": 2.0},
                {"preset": "azure-kinect", "sigma_m": 0.008, "multipath": 3.0})),
    Corruption("holes", "depth",
               "missing-depth blobs (white noise smoothed by a 6 px Gaussian, thresholded) "
               "over a fraction of the valid pixels",
               ({"fraction": 0.05}, {"fraction": 0.15}, {"fraction": 0.30})),
    Corruption("scale", "depth", "depth-scale bias: valid depth x (1 + bias)",
               ({"bias": 0.005}, {"bias": 0.01}, {"bias": 0.02})),
    Corruption("quantisation", "depth",
               "disparity-like steps: 1/z rounded to multiples of step_mm_at_1m / 1000 m^-1, "
               "a depth step of step_mm_at_1m * z^2 mm (z in m)",
               ({"step_mm_at_1m": 2.0}, {"step_mm_at_1m": 4.0}, {"step_mm_at_1m": 8.0})),
    Corruption("exposure", "colour",
               "exposure change of +-ev stops in linear light (gamma 2.2), the sign drawn per "
               "frame, clipped at white",
               ({"ev": 0.5}, {"ev": 1.0}, {"ev": 1.5})),
    Corruption("gamma", "colour",
               "tone curve 255 (c / 255)^g, g = gamma or 1 / gamma drawn per frame",
               ({"gamma": 1.4}, {"gamma": 1.8}, {"gamma": 2.5})),
    Corruption("white-balance", "colour",
               "linear-light gains (1 + shift, 1, 1 - shift) on (R, G, B), warm or cool drawn "
               "per frame",
               ({"shift": 0.15}, {"shift": 0.3}, {"shift": 0.5})),
    Corruption("blur", "colour", "Gaussian blur (sigma_px, px)",
               ({"sigma_px": 1.0}, {"sigma_px": 2.0}, {"sigma_px": 4.0})),
    Corruption("jpeg", "colour", "JPEG compression (PIL quality)",
               ({"quality": 30}, {"quality": 15}, {"quality": 5})),
    Corruption("dilate", "masks", "every mask dilated by px (as --mask-perturb dilate:N)",
               ({"px": 2}, {"px": 4}, {"px": 8})),
    Corruption("erode", "masks", "every mask eroded by px (as --mask-perturb erode:N)",
               ({"px": 2}, {"px": 4}, {"px": 8})),
    Corruption("jitter", "masks",
               "Mask R-CNN-like: the mask's box resampled to a res x res grid and back (area "
               "average, bilinear, threshold 0.5), its boundary moved by a smooth random field "
               "(6 px correlation) of std amplitude_px",
               ({"res": 28, "amplitude_px": 1.0}, {"res": 28, "amplitude_px": 2.0},
                {"res": 14, "amplitude_px": 4.0})),
)

#: The registered sensor model each sensor corruption renders with
#: (:func:`priorpose.synth.sensors.build_sensor`).
_SENSORS = {"active-stereo": "active-stereo", "tof": "tof"}


def select_corruptions(families: Sequence[str] | None = None,
                       names: Sequence[str] | None = None) -> list[str]:
    """The corruptions to run, in table order: those of ``families`` (default all), only
    ``names`` among them when given.

    Raises:
        UnknownNameError: a family or corruption that does not exist (the valid ones listed).
        ConfigError: a named corruption is not in the selected families.
    """
    fams = list(FAMILIES) if families is None else list(families)
    for f in fams:
        if f not in FAMILIES:
            raise UnknownNameError("corruption family", f, FAMILIES)
    if names is None:
        return [n for n, c in CORRUPTIONS.items() if c.family in fams]
    for n in names:
        if n not in CORRUPTIONS:
            raise UnknownNameError("corruption", n, CORRUPTIONS)
    outside = [n for n in names if CORRUPTIONS[n].family not in fams]
    if outside:
        raise ConfigError(f"corruptions {outside} are not in the families {fams}; add their "
                          f"family ({sorted({CORRUPTIONS[n].family for n in outside})}) to "
                          "--families or leave --families out")
    return [n for n in CORRUPTIONS if n in names]


def _params(name: str, severity: int) -> Mapping[str, Any]:
    if name not in CORRUPTIONS:
        raise UnknownNameError("corruption", name, CORRUPTIONS)
    if severity not in (1, 2, 3):
        raise InvalidInputError(f"severity {severity!r} is not valid. Valid: [1, 2, 3]")
    return CORRUPTIONS[name].severities[severity - 1]


# ----------------------------------------------------------------------------- corruptions


def _stored(depth_m: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint16 millimetres, as :func:`~priorpose.data.nocs_format.write_frame`
    stores a depth in metres (NaN and negatives 0)."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0)
    return np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)


def corrupt_depth(depth: np.ndarray, name: str, severity: int,
                  rng: np.random.Generator) -> np.ndarray:
    """A depth corruption that works on the depth alone (``holes``, ``scale``,
    ``quantisation``; the sensor corruptions re-render the scene: :func:`condition_inputs`).

    Args:
        depth: ``(H, W)`` float depth (m, 0 or NaN missing).
        name, severity: the row and severity (1-3) of :data:`CORRUPTIONS`.
        rng: the generator of the random ones (``holes``).

    Returns:
        ``(H, W)`` float32 depth (m, 0 missing).
    """
    p = _params(name, severity)
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0)
    valid = d > 0
    if name == "scale":
        return (d * (1.0 + float(p["bias"]))).astype(np.float32)
    if name == "quantisation":
        du = float(p["step_mm_at_1m"]) * 1e-3  # m^-1: a step of du z^2 in depth
        out = np.zeros_like(d)
        inv = np.rint(1.0 / d[valid] / du) * du
        out[valid] = np.where(inv > 0, 1.0 / np.maximum(inv, 1e-12), 0.0)
        return out.astype(np.float32)
    if name == "holes":
        from scipy import ndimage

        field = ndimage.gaussian_filter(rng.standard_normal(d.shape), _HOLE_SIGMA_PX)
        out = d.copy()
        if valid.any():
            thr = np.quantile(field[valid], 1.0 - float(p["fraction"]))
            out[valid & (field > thr)] = 0.0
        return out.astype(np.float32)
    raise InvalidInputError(f"corrupt_depth: {name!r} is not a depth-only corruption. Valid: "
                            "['holes', 'quantisation', 'scale']")


def _to_linear(color: np.ndarray) -> np.ndarray:
    return (np.asarray(color, dtype=np.float64) / 255.0) ** _GAMMA


def _from_linear(lin: np.ndarray) -> np.ndarray:
    return (np.clip(lin, 0.0, 1.0) ** (1.0 / _GAMMA) * 255.0 + 0.5).astype(np.uint8)


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def corrupt_colour(color: np.ndarray, name: str, severity: int,
                   rng: np.random.Generator) -> np.ndarray:
    """A colour corruption of :data:`CORRUPTIONS` (family ``colour``).

    Args:
        color: ``(H, W, 3)`` uint8 RGB.
        name, severity: the row and severity (1-3).
        rng: the generator of the per-frame draws (the sign of an exposure, gamma or
            white-balance change).

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    p = _params(name, severity)
    c = np.asarray(color, dtype=np.uint8)
    if name == "exposure":
        return _from_linear(_to_linear(c) * 2.0 ** (_sign(rng) * float(p["ev"])))
    if name == "gamma":
        g = float(p["gamma"]) ** _sign(rng)
        return (np.clip((c / 255.0) ** g, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if name == "white-balance":
        w = _sign(rng) * float(p["shift"])
        return _from_linear(_to_linear(c) * np.array([1.0 + w, 1.0, 1.0 - w]))
    if name == "blur":
        from scipy import ndimage

        s = float(p["sigma_px"])
        out = ndimage.gaussian_filter(c.astype(np.float64), (s, s, 0))
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if name == "jpeg":
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(c).save(buf, format="JPEG", quality=int(p["quality"]))
        buf.seek(0)
        return np.asarray(Image.open(buf).convert("RGB"), dtype=np.uint8)
    raise InvalidInputError(f"corrupt_colour: {name!r} is not a colour corruption. Valid: "
                            f"{[n for n, r in CORRUPTIONS.items() if r.family == 'colour']}")


def _resample_box(mask: np.ndarray, res: int) -> np.ndarray:
    """The mask through a ``res x res`` grid over its box and back (Mask R-CNN's mask head
    output pasted into its box: area average down, bilinear up, threshold 0.5)."""
    from PIL import Image

    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    box = Image.fromarray(mask[y0:y1, x0:x1].astype(np.float32), mode="F")
    low = box.resize((res, res), Image.Resampling.BOX)
    up = np.asarray(low.resize((x1 - x0, y1 - y0), Image.Resampling.BILINEAR))
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = up >= 0.5
    return out


def corrupt_mask(mask: np.ndarray, name: str, severity: int,
                 rng: np.random.Generator) -> np.ndarray:
    """A mask corruption of :data:`CORRUPTIONS` (family ``masks``).

    Args:
        mask: ``(H, W)`` bool, one object's mask.
        name, severity: the row and severity (1-3).
        rng: the generator of ``jitter``'s boundary field.

    Returns:
        ``(H, W)`` bool (empty where erosion or jitter removed every pixel: the estimator then
        reports ``empty_mask``, a missed object).
    """
    from scipy import ndimage

    from priorpose.eval.runner import mask_perturbation

    p = _params(name, severity)
    m = np.asarray(mask, dtype=bool)
    if name in ("dilate", "erode"):
        return np.asarray(mask_perturbation(f"{name}:{int(p['px'])}")(m), dtype=bool)
    if name != "jitter":
        raise InvalidInputError(f"corrupt_mask: {name!r} is not a mask corruption. Valid: "
                                "['dilate', 'erode', 'jitter']")
    if not m.any():
        return m.copy()
    amp = float(p["amplitude_px"])
    low = _resample_box(m, int(p["res"]))
    ys, xs = np.nonzero(m | low)
    pad = int(math.ceil(4 * amp)) + 2
    H, W = m.shape
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + 1 + pad, H)
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + 1 + pad, W)
    crop = low[y0:y1, x0:x1]
    if not crop.any() or crop.all():  # nothing left, or no boundary inside the image
        out = np.zeros_like(m)
        out[y0:y1, x0:x1] = crop
        return out
    # signed distance to the boundary (px, + inside): the boundary moves by the field's value
    sd = ndimage.distance_transform_edt(crop) - ndimage.distance_transform_edt(~crop)
    field = ndimage.gaussian_filter(rng.standard_normal(crop.shape), _JITTER_SIGMA_PX)
    field *= amp / max(float(field.std()), 1e-12)
    out = np.zeros_like(m)
    out[y0:y1, x0:x1] = (sd + field) > 0
    return out


# ----------------------------------------------------------------------------- frames


@dataclass(frozen=True, eq=False)
class BenchFrame:
    """One clean test frame, as ``priorpose eval`` reads it.

    Attributes:
        index: the frame's index in the SynthNOCS test split.
        image_id: its record id (``folder/XXXX``, as :func:`~priorpose.eval.runner.run_dataset`
            names it).
        frame: the clean colour ``(H, W, 3)`` uint8 and depth ``(H, W)`` m (read back from the
            written files: millimetre steps), camera intrinsics.
        objects: the scored ground-truth objects
            (:func:`~priorpose.eval.runner.scored_objects`), in the frame's order.
        masks: ``(H, W)`` bool ground-truth mask of each of ``objects``.
        scene: the scene the frame was rendered from (after its redraws), for the sensor
            corruptions.
    """

    index: int
    image_id: str
    frame: RGBDFrame
    objects: list[Any]
    masks: list[np.ndarray]
    scene: Any


def load_test_frames(frames: int, progress: bool = False) -> tuple[list[BenchFrame],
                                                                   tuple[str, ...]]:
    """Render the first ``frames`` SynthNOCS test frames with the dataset generator (what
    ``priorpose synth --split test --frames N`` writes) to a temporary folder and read them
    back as ``priorpose eval`` does.

    Returns:
        The frames, in index order, and the class table of their records.

    Raises:
        InvalidInputError: ``frames`` < 1.
    """
    from dataclasses import replace

    from priorpose.data.generate import frame_prefix, generate, redraw_seed
    from priorpose.data.nocs_format import dataset_categories, list_frames, read_frame
    from priorpose.data.synthnocs import SYNTHNOCS
    from priorpose.eval.runner import scored_objects
    from priorpose.synth import sample_scene

    if frames < 1:
        raise InvalidInputError(f"frames must be >= 1, got {frames}")
    cfg = replace(SYNTHNOCS["test"], frames=int(frames))
    with tempfile.TemporaryDirectory(prefix="synthnocs-c-") as tmp:
        manifest = generate(tmp, cfg, workers=1, progress=progress, name="SynthNOCS")
        refs = {r.prefix.relative_to(Path(tmp) / "test").as_posix(): r
                for r in list_frames(tmp, "test")}
        chosen = [refs[frame_prefix(i)] for i in range(frames)]
        categories = dataset_categories(chosen)
        out = []
        for i, ref in enumerate(chosen):
            nf = read_frame(ref, with_coord=False)
            objs = scored_objects(nf, categories)
            draw = int(manifest.get("redrawn", {}).get(str(i), 0))
            scene = sample_scene(redraw_seed(cfg.seed, cfg.split, i, draw), cfg.intrinsics,
                                 split=cfg.split, n_objects=cfg.n_objects,
                                 n_distractors=cfg.n_distractors, categories=cfg.categories)
            out.append(BenchFrame(i, ref.name, nf.frame, objs,
                                  [nf.instance_mask == o.instance_id for o in objs], scene))
    return out, categories


def _rng(seed: int, name: str, severity: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), int(severity),
                                  int(index)])


def condition_inputs(frames: Sequence[BenchFrame], name: str, severity: int, seed: int = 0,
                     threads: int = 1) -> list[tuple[RGBDFrame, list[np.ndarray]]]:
    """The estimator's inputs of every frame under one corruption: ``(frame, masks)``.

    ``name="clean"`` (severity ignored) gives the clean frames. Depth is stored as the
    dataset stores it (uint16 mm) and read back.

    Raises:
        DatasetError: a corrupted frame is not a plausible RGB-D frame (the message names it).
    """
    from priorpose.data.synthnocs import SYNTHNOCS
    from priorpose.synth import render_scene
    from priorpose.synth.sensors import build_sensor

    if name == "clean":
        return [(f.frame, list(f.masks)) for f in frames]
    p = _params(name, severity)
    family = CORRUPTIONS[name].family
    out = []
    for f in frames:
        rng = _rng(seed, name, severity, f.index)
        color, depth, masks = f.frame.color, f.frame.depth, list(f.masks)
        try:
            if name in _SENSORS:
                sensor = build_sensor(_SENSORS[name], dict(p), seed=SYNTHNOCS["test"].seed)
                depth = render_scene(f.scene, sensor=sensor, nthreads=threads).frame.depth
            elif family == "depth":
                depth = corrupt_depth(depth, name, severity, rng)
            elif family == "colour":
                color = corrupt_colour(color, name, severity, rng)
            else:
                masks = [corrupt_mask(m, name, severity, rng) for m in masks]
            frame = (f.frame if family == "masks" else
                     RGBDFrame.from_arrays(color, _stored(depth), f.frame.intrinsics,
                                           depth_scale=1000.0))
        except InvalidInputError as e:
            raise DatasetError(f"test frame {f.index} ({f.image_id}) under {name} severity "
                               f"{severity} is not a plausible RGB-D frame: {e}; leave this "
                               "corruption out (--corruptions) and report the frame") from e
        out.append((frame, masks))
    return out


# ----------------------------------------------------------------------------- running


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else round(float(x), 4)


def _estimate(estimator: Any, frames: Sequence[BenchFrame],
              inputs: Sequence[tuple[RGBDFrame, list[np.ndarray]]],
              categories: tuple[str, ...]) -> tuple[dict[str, float | None], float, int]:
    """mAP (%) of :data:`METRICS`, the seconds ``predict`` took and the objects estimated."""
    from priorpose.core import Detection
    from priorpose.eval.protocol import evaluate
    from priorpose.eval.runner import frame_record

    records, predict_s, n = [], 0.0, 0
    for f, (frame, masks) in zip(frames, inputs):
        dets = [Detection(m, o.category, 1.0) for m, o in zip(masks, f.objects)]
        t0 = time.perf_counter()
        preds = estimator.predict(frame, dets) if dets else []
        predict_s += time.perf_counter() - t0
        n += len(dets)
        records.append(frame_record(f.image_id, f.objects, preds, categories))
    head = evaluate(records, iou="official", categories=categories).headline()
    return {m: _num(head[m]) for m in METRICS}, predict_s, n


def _drop(clean: Mapping[str, float | None], value: Mapping[str, float | None]
          ) -> dict[str, float | None]:
    return {m: (None if clean[m] is None or value[m] is None else round(clean[m] - value[m], 4))
            for m in METRICS}


def _mean(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return round(float(np.mean(v)), 4) if v else None


def run_robustness(
    presets: Sequence[str], frames: int = DEFAULT_FRAMES, *, families: Sequence[str] | None = None,
    corruptions: Sequence[str] | None = None, severities: Sequence[int] = (1, 2, 3),
    seed: int = 0, threads: int = 1, progress: bool = True, command: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run SynthNOCS-C: every preset on the clean frames and under every corruption.

    Args:
        presets: estimator configs (a preset name or a file, as ``priorpose eval --config``).
        frames: the first N SynthNOCS test frames.
        families, corruptions: which corruptions (:func:`select_corruptions`).
        severities: from 1, 2, 3.
        seed: the corruption generators' seed.
        threads: Open3D ray-casting threads of the sensor renders (set PyTorch's yourself).
        progress: a progress bar.
        command: the command line recorded (default ``sys.argv``).
        log: called with one line per finished condition (e.g. ``print``).

    Returns:
        The JSON-ready result: ``metadata``, ``metrics``, ``corruptions`` (the table rows
        run), ``clean`` (preset -> mAP %), ``results`` (preset -> corruption -> severity ->
        ``mAP``, ``drop``), ``mean_drop`` (preset -> family -> metric: the mean drop over
        the family's corruptions and severities), ``timing``.

    Raises:
        ConfigError, UnknownNameError: an unknown preset, family, corruption or severity.
    """
    from tqdm import tqdm

    from priorpose.estimator import PoseEstimator

    presets = list(dict.fromkeys(presets))
    if not presets:
        raise ConfigError("no presets given; pass --presets priorpose,default,geometric")
    names = select_corruptions(families, corruptions)
    sev = sorted(set(int(s) for s in severities))
    if not sev or any(s not in (1, 2, 3) for s in sev):
        raise InvalidInputError(f"severities {list(severities)} are not valid: choose from "
                                "1, 2, 3 (--severities 1,2,3)")
    started = time.perf_counter()
    date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    estimators = {p: PoseEstimator.from_config(p, checkpoint=None) for p in presets}
    t0 = time.perf_counter()
    bench_frames, categories = load_test_frames(frames)
    load_s = time.perf_counter() - t0
    conditions = [("clean", 0)] + [(n, s) for n in names for s in sev]
    clean: dict[str, Any] = {}
    results: dict[str, dict[str, dict[str, Any]]] = {p: {} for p in presets}
    predict_s = {p: 0.0 for p in presets}
    objects = {p: 0 for p in presets}
    prepare_s: dict[str, float] = {}
    bar = tqdm(total=len(conditions) * len(presets), desc="robustness", unit="run",
               disable=not progress)
    try:
        for name, s in conditions:
            key = name if name == "clean" else f"{name}:{s}"
            t0 = time.perf_counter()
            inputs = condition_inputs(bench_frames, name, s, seed, threads)
            prepare_s[key] = round(time.perf_counter() - t0, 3)
            for p in presets:
                mAP, secs, n = _estimate(estimators[p], bench_frames, inputs, categories)
                predict_s[p] += secs
                objects[p] += n
                if name == "clean":
                    clean[p] = mAP
                else:
                    results[p].setdefault(name, {})[str(s)] = {"mAP": mAP,
                                                               "drop": _drop(clean[p], mAP)}
                bar.update()
                if log is not None:
                    log(f"{p:>12s}  {key:<16s} " + "  ".join(
                        f"{m} {'-' if mAP[m] is None else f'{mAP[m]:.1f}'}" for m in METRICS))
    finally:
        bar.close()
    mean_drop = {p: {fam: {m: _mean([results[p][n][str(s)]["drop"][m] for n in names
                                      if CORRUPTIONS[n].family == fam for s in sev])
                           for m in METRICS}
                     for fam in FAMILIES if any(CORRUPTIONS[n].family == fam for n in names)}
                 for p in presets}
    runs = len(conditions)
    return {
        "benchmark": "SynthNOCS-C",
        "metadata": {
            "date": date, "command": command if command is not None else shlex.join(sys.argv),
            "frames": len(bench_frames), "objects": sum(len(f.objects) for f in bench_frames),
            "split": "SynthNOCS test (priorpose synth --split test, seed 2026)",
            "masks": "ground-truth instance masks and categories", "seed": seed,
            "threads": threads, "presets": presets, "severities": sev,
            "machine": machine_info(), "git": git_state(), "versions": versions(),
        },
        "metrics": {"names": list(METRICS), "unit": "%", "heatmap": HEATMAP_METRIC,
                    "definition": "official-IoU mAP, the mean over the six NOCS classes "
                                  "(priorpose eval's headline); drop = clean - corrupted, "
                                  "points"},
        "corruptions": {n: {"family": CORRUPTIONS[n].family, "what": CORRUPTIONS[n].what,
                            "severities": {str(s): dict(CORRUPTIONS[n].severities[s - 1])
                                           for s in sev}} for n in names},
        "clean": clean, "results": results, "mean_drop": mean_drop,
        "timing": {
            "load_frames_s": round(load_s, 3), "prepare_s": prepare_s,
            "predict_s_per_frame": {p: round(predict_s[p] / (runs * len(bench_frames)), 4)
                                    for p in presets},
            "ms_per_object": {p: round(1000 * predict_s[p] / max(objects[p], 1), 2)
                              for p in presets},
            "total_s": round(time.perf_counter() - started, 1),
        },
    }


def merge_robustness(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Runs of other presets on the same frames, corruptions, severities and seed, as one result
    (presets in the order given; a preset in two runs keeps the first run's numbers).

    The metadata is the first run's, with ``presets`` the union and ``merged`` each run's
    command, date and git commit; the timing is per run (``timing`` a list).

    Raises:
        InvalidInputError: no runs, or runs that differ in frames, corruptions, severities or
            seed (their numbers are not comparable).
    """
    import copy

    if not results:
        raise InvalidInputError("nothing to merge: give two or more robustness.json files")
    first = results[0]
    keys = ("frames", "objects", "severities", "seed")
    for r in results[1:]:
        diff = [k for k in keys if r["metadata"].get(k) != first["metadata"].get(k)]
        if diff or list(r["corruptions"]) != list(first["corruptions"]):
            raise InvalidInputError(
                "robustness runs differ in " + ", ".join(diff or ["corruptions"]) + ": merge "
                "only runs of the same frames, corruptions, severities and seed")
    out = copy.deepcopy(dict(first))
    for r in results[1:]:
        for key in ("clean", "results", "mean_drop"):
            for preset, value in r[key].items():
                out[key].setdefault(preset, copy.deepcopy(value))
    out["metadata"]["presets"] = list(out["clean"])
    out["metadata"]["merged"] = [{k: r["metadata"].get(k) for k in ("command", "date", "git")}
                                 for r in results]
    out["timing"] = [r["timing"] for r in results]
    return out


# ----------------------------------------------------------------------------- reporting


def _cells(result: Mapping[str, Any], metric: str) -> tuple[list[str], list[str], np.ndarray]:
    presets = list(result["clean"])
    names = list(result["corruptions"])
    grid = np.full((len(presets), len(names)), np.nan)
    for i, p in enumerate(presets):
        for j, n in enumerate(names):
            v = [r["drop"][metric] for r in result["results"][p][n].values()
                 if r["drop"][metric] is not None]
            if v:
                grid[i, j] = float(np.mean(v))
    return presets, names, grid


def plot_heatmap(result: Mapping[str, Any], path: str | Path,
                 metric: str = HEATMAP_METRIC) -> Path:
    """The heat map: presets (rows) x corruptions (columns), colour and number = the drop of
    ``metric`` against clean (points, the mean over the severities run); a PNG (Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    presets, names, grid = _cells(result, metric)
    if not names:
        raise InvalidInputError("the result has no corruptions to plot")
    finite = grid[np.isfinite(grid)]
    lim = max(1.0, float(np.abs(finite).max()) if finite.size else 1.0)
    fig, ax = plt.subplots(figsize=(max(6.5, 2.5 + 0.75 * len(names)),
                                    2.4 + 0.55 * len(presets)))
    im = ax.imshow(grid, cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -lim, lim), aspect="auto")
    for i in range(len(presets)):
        for j in range(len(names)):
            v = grid[i, j]
            ax.text(j, i, "-" if not np.isfinite(v) else f"{v:.1f}", ha="center", va="center",
                    fontsize=8, color="white" if np.isfinite(v) and abs(v) > 0.6 * lim
                    else "black")
    clean = result["clean"]
    ax.set_yticks(range(len(presets)), [
        f"{p} ({'-' if clean[p][metric] is None else f'{clean[p][metric]:.1f}'})"
        for p in presets])
    ax.set_xticks(range(len(names)), [f"{n}\n{result['corruptions'][n]['family']}"
                                      for n in names], rotation=45, ha="right", fontsize=8)
    sev = ",".join(str(s) for s in result["metadata"]["severities"])
    ax.set_title(f"SynthNOCS-C: drop in {metric} mAP against clean (points; clean mAP in "
                 f"brackets)\nmean of severities {sev}; {result['metadata']['frames']} test "
                 "frames, ground-truth masks", fontsize=9)
    fig.colorbar(im, ax=ax, label="drop (+ is worse)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_robustness(result: Mapping[str, Any], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``out_dir/robustness.json`` and ``out_dir/robustness.png``; returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "robustness.json"
    js.write_text(json.dumps(result, indent=2) + "\n")
    return js, plot_heatmap(result, out / "robustness.png")


def format_summary(result: Mapping[str, Any], metric: str = HEATMAP_METRIC) -> str:
    """A fixed-width table: per preset, clean ``metric`` and its drop per corruption (mean
    over the severities run) and per family."""
    presets, names, grid = _cells(result, metric)
    fams = [f for f in FAMILIES if any(result["corruptions"][n]["family"] == f for n in names)]
    head = ["preset", f"clean {metric}", *names, *(f"{f} mean" for f in fams)]
    rows = [head]
    for i, p in enumerate(presets):
        c = result["clean"][p][metric]
        fam = [result["mean_drop"][p][f][metric] for f in fams]
        rows.append([p, "-" if c is None else f"{c:.1f}",
                     *("-" if not np.isfinite(v) else f"{v:+.1f}" for v in grid[i]),
                     *("-" if v is None else f"{v:+.1f}" for v in fam)])
    w = [max(len(r[k]) for r in rows) for k in range(len(head))]
    lines = ["  ".join(x.ljust(w[k]) for k, x in enumerate(r)) for r in rows]
    return f"drop in {metric} mAP against clean (points, + is worse)\n" + "\n".join(lines)


def corruption_table_markdown() -> str:
    """The corruption table as a Markdown table (docs/benchmarks.md holds this text)."""
    def fmt(p: Mapping[str, Any]) -> str:
        return ", ".join(f"{k} {v}" for k, v in p.items())

    lines = ["| corruption | family | what | severity 1 | severity 2 | severity 3 |",
             "|---|---|---|---|---|---|"]
    for c in CORRUPTIONS.values():
        lines.append(f"| `{c.name}` | {c.family} | {c.what} | "
                     + " | ".join(fmt(p) for p in c.severities) + " |")
    return "\n".join(lines)
