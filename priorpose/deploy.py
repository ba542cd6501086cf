"""Deploying a PriorPose model: export its network, check the file against PyTorch on rendered
objects, and time the runtimes (``priorpose export``, ``priorpose bench runtime``).

A *model* is named the way every other command names one: an estimator preset or config file
whose backend has a network (``priorpose``, ``default``, ``priorpose-align``, ...; its
``model`` or ``checkpoint`` gives the weights), a registered model name
(``priorpose.cpu-small-v7``, :mod:`priorpose.models.registry`), or a checkpoint path (an
inference ``.safetensors``, a checkpoint folder or a run folder; the backend follows the
checkpoint's variant).

The check feeds the network what :meth:`PoseEstimator.predict` feeds it: the objects of
rendered frames (:mod:`priorpose.synth`, or a NOCS-format folder's frames with their ground-truth
masks) through :meth:`PoseEstimator.observe` and :meth:`NeuralBackend.network_inputs`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from priorpose.backends.base import ObservationBatch
from priorpose.backends.neural import BACKEND_VARIANTS, NeuralBackend
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.errors import CheckpointError, ConfigError
from priorpose.estimator import PoseEstimator
from priorpose.estimator.config import ComponentConfig, available_presets, load_config
from priorpose.models.export import (
    OnnxRuntimeNetwork,
    export_network,
    load_torchscript,
    read_export_info,
)
from priorpose.models.io import NetInputs
from priorpose.timing import mean_seconds

__all__ = [
    "TOLERANCE",
    "ExportCheck",
    "network_estimator",
    "rendered_frames",
    "dataset_frames",
    "observation_batches",
    "check_export",
    "export_model",
    "bench_runtimes",
]

#: largest absolute difference allowed between an export's outputs and PyTorch's
TOLERANCE = 1e-4


def network_estimator(model: str | Path, device: str = "cpu",
                      backend_params: dict[str, Any] | None = None) -> PoseEstimator:
    """The estimator of ``model`` (module docstring) reduced to its network: ground-truth
    detections only (no segmenter, classifier or refiner).

    Args:
        model: a preset, a config file, or a checkpoint path.
        device: the torch device.
        backend_params: replace these parameters of the backend (e.g. ``runtime``).

    Raises:
        ConfigError: the model's backend has no network (the message lists the presets that
            have one).
    """
    path = Path(model).expanduser()
    preset = not path.suffix and "/" not in str(model)  # load_config's rule for a preset name
    if not preset and (path.suffix == ".safetensors" or path.is_dir()):
        from priorpose.backends.neural import build_network
        from priorpose.train.checkpoint import load_checkpoint

        _, config = load_checkpoint(path)
        try:
            variant = build_network(config).cfg.variant
        except ConfigError as e:
            raise CheckpointError(f"checkpoint {path} has an unusable model config: {e}") from e
        name = next(n for n, v in BACKEND_VARIANTS.items() if v == variant)
        cfg = load_config({"backend": name, "checkpoint": str(path.resolve())})
    else:
        cfg = load_config(str(model))
    if cfg.backend.name not in BACKEND_VARIANTS:
        with_net = [p for p in available_presets()
                    if load_config(p).backend.name in BACKEND_VARIANTS]
        raise ConfigError(f"model {str(model)!r} uses backend {cfg.backend.name!r}, which has no "
                          f"network to export. Models with one: {with_net}, or a checkpoint path")
    backend = ComponentConfig(cfg.backend.name, {**cfg.backend.params, **(backend_params or {})})
    return PoseEstimator.from_config(cfg, backend=backend, device=device, segmenter=False,
                                     classifier=False, refine=False)


def rendered_frames(n_frames: int = 2, seed: int = 7, split: str = "val",
                    camera: Any = None) -> list[tuple[RGBDFrame, list[Detection]]]:
    """``n_frames`` rendered SynthNOCS-style frames (seeds ``seed, seed + 1, ...`` of
    ``split``'s instances, depth noise on) with their ground-truth detections."""
    from priorpose.synth import render_scene, sample_scene
    from priorpose.synth.noise import DepthNoise

    out = []
    for s in range(seed, seed + n_frames):
        scene = render_scene(sample_scene(s, camera, split=split, n_objects=(3, 5)),
                             noise=DepthNoise(), seed=s)
        out.append((scene.frame, scene.detections()))
    return out


def dataset_frames(data: str | Path, limit: int = 4, split: str | None = None
                   ) -> list[tuple[RGBDFrame, list[Detection]]]:
    """The first ``limit`` frames of a NOCS-format folder with their ground-truth detections
    (the evaluation's "GT masks"; :func:`priorpose.eval.runner.run_dataset`)."""
    from priorpose.core import NOCS_CATEGORIES
    from priorpose.data.nocs_format import list_frames, read_frame
    from priorpose.errors import DatasetError

    refs = list_frames(data, split)[:limit]
    if not refs:
        raise DatasetError(f"{data} holds no frames (*_color.png with a _meta.txt)")
    out = []
    for ref in refs:
        nf = read_frame(ref, with_models=False, with_coord=False)
        dets = [Detection(nf.instance_mask == o.instance_id, o.category, 1.0)
                for o in nf.objects if o.category in NOCS_CATEGORIES
                and np.any(nf.instance_mask == o.instance_id)]
        out.append((nf.frame, dets))
    return out


def observation_batches(estimator: PoseEstimator,
                        frames: Sequence[tuple[RGBDFrame, Sequence[Detection]]]
                        ) -> list[ObservationBatch]:
    """One batch per frame of the objects ``estimator.predict`` would give its backend (with
    enough depth and a category the network knows)."""
    cats = set(estimator.backend.net.cfg.categories) & set(estimator.priors)
    batches = []
    for frame, dets in frames:
        keep = [(d, o) for d in dets if d.category in cats
                for o in [estimator.observe(frame, d)] if o is not None]
        if keep:
            batches.append(ObservationBatch(
                frame, [d for d, _ in keep], [o for _, o in keep],
                [d.category for d, _ in keep],  # type: ignore[misc]
                [estimator.priors[d.category] for d, _ in keep]))  # type: ignore[index]
    return batches


@dataclass(frozen=True)
class ExportCheck:
    """An export's outputs against PyTorch's on the same inputs.

    Attributes:
        max_abs_diff: per output name, the largest absolute difference (its unit: m for
            ``translation``/``size``, NOCS units for ``nocs``/``model``, none otherwise).
        objects: objects compared.
        tolerance: the bound every difference must stay under.
    """

    max_abs_diff: dict[str, float]
    objects: int
    tolerance: float = TOLERANCE

    @property
    def ok(self) -> bool:
        return all(d <= self.tolerance for d in self.max_abs_diff.values())

    @property
    def worst(self) -> float:
        return max(self.max_abs_diff.values(), default=0.0)

    def summary(self) -> str:
        diffs = ", ".join(f"{k} {v:.2e}" for k, v in self.max_abs_diff.items())
        verdict = "ok" if self.ok else "FAILED"
        return (f"max abs diff to PyTorch on {self.objects} objects: {self.worst:.2e} "
                f"({verdict}, tolerance {self.tolerance:g}): {diffs}")


def check_export(backend: NeuralBackend, path: str | Path, batches: Sequence[ObservationBatch],
                 tolerance: float = TOLERANCE) -> ExportCheck:
    """Run the exported file and ``backend.net`` on the same network inputs; compare outputs.

    Raises:
        CheckpointError: the file was not exported from ``backend.net``'s weights.
    """
    from priorpose.models.export import weights_fingerprint

    info = read_export_info(path)
    if info.weights_sha256 != weights_fingerprint(backend.net):
        raise CheckpointError(f"{path} was not exported from this model's weights")
    if info.format == "onnx":
        ort_net = OnnxRuntimeNetwork(path)

        def run(inputs: NetInputs) -> dict[str, Any]:
            return ort_net(inputs)._asdict()
    else:
        module, _ = load_torchscript(path)

        def run(inputs: NetInputs) -> dict[str, Any]:
            with torch.no_grad():
                outs = module(*(getattr(inputs, k) for k in info.inputs))
            return dict(zip(info.outputs, outs))

    diffs: dict[str, float] = {k: 0.0 for k in info.outputs}
    n = 0
    for batch in batches:
        inputs = backend.network_inputs(batch).to("cpu")
        with torch.no_grad():
            ref = backend.net.to("cpu")(inputs)._asdict()
        got = run(inputs)
        for k in info.outputs:
            d = (torch.as_tensor(got[k]).double() - ref[k].double()).abs().max()  # type: ignore[union-attr]
            diffs[k] = max(diffs[k], float(d))
        n += len(batch)
    backend.net.to(backend.device)
    return ExportCheck(diffs, n, tolerance)


def export_model(model: str | Path, fmt: str, out: str | Path, batch_size: int = 1,
                 frames: Sequence[tuple[RGBDFrame, Sequence[Detection]]] | None = None,
                 tolerance: float = TOLERANCE) -> tuple[Path, ExportCheck]:
    """Export ``model``'s network to ``out`` and check it on ``frames`` (default: two
    rendered frames, :func:`rendered_frames`).

    Returns:
        The file and its check. The file is written whatever the check says; callers decide
        (``priorpose export`` exits non-zero on a failed check).
    """
    est = network_estimator(model)
    backend = est.backend
    assert isinstance(backend, NeuralBackend)
    path = export_network(backend.net.to("cpu"), out, fmt, batch_size)
    batches = observation_batches(est, frames if frames is not None else rendered_frames())
    if not batches:
        raise ConfigError("the check frames hold no object the model can estimate")
    return path, check_export(backend, path, batches, tolerance)


def _ms(fn, repeats: int, warmup: int = 2) -> float:
    return 1000 * mean_seconds(fn, repeats, warmup)


def bench_runtimes(model: str | Path = "priorpose", onnx_files: dict[int, Path] | None = None,
                   batches: Sequence[int] = (1, 8), threads: int = 2, repeats: int = 20,
                   frames: Sequence[tuple[RGBDFrame, Sequence[Detection]]] | None = None,
                   workdir: str | Path | None = None) -> list[dict[str, Any]]:
    """Latency of the network alone and of a whole ``predict``, PyTorch against onnxruntime.

    Args:
        model: the model (module docstring).
        onnx_files: batch size -> its ONNX export; missing batches are exported into
            ``workdir`` (a temporary folder by default) first, untimed.
        batches: batch sizes of the network-alone rows (real objects of ``frames``, repeated
            to fill a batch).
        threads: torch and onnxruntime intra-op threads.
        repeats: timed calls per network row (after 2 untimed ones); the ``predict`` rows time
            ``max(1, repeats // 4)`` passes over all frames (after 1 untimed pass).
        frames: frames with detections (default: four rendered frames). ``predict`` runs the
            estimator of ``model`` less its segmenter, classifier and refiner: observation
            extraction, the network, the Umeyama fit and the estimator's own checks.

    Returns:
        Rows ``{what, runtime, batch, ms, ms_per_object}``: ``ms`` per network call, or per
        pass over the frames for ``predict`` (``batch`` ``"frame"``: each frame's objects go
        to the backend together).
    """
    import tempfile

    torch.set_num_threads(threads)
    frames = list(frames if frames is not None else rendered_frames(4))
    rows: list[dict[str, Any]] = []
    est = network_estimator(model)
    backend = est.backend
    assert isinstance(backend, NeuralBackend)
    flat = [b.subset([i]) for b in observation_batches(est, frames) for i in range(len(b))]
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        files = dict(onnx_files or {})
        for B in sorted(set(batches) | {1}):
            if B not in files:
                files[B] = export_network(backend.net, Path(tmp) / f"b{B}.onnx", "onnx", B)
        for B in batches:
            items = [flat[i % len(flat)] for i in range(B)]
            batch = ObservationBatch(None, [x.detections[0] for x in items],  # type: ignore[arg-type]
                                     [x.observations[0] for x in items],
                                     [x.categories[0] for x in items], [x.priors[0] for x in items])
            inputs = backend.network_inputs(batch)
            ort_net = OnnxRuntimeNetwork(files[B], threads)
            with torch.inference_mode():
                t_torch = _ms(lambda x=inputs: backend.net(x), repeats)
            t_ort = _ms(lambda x=inputs, f=ort_net: f(x), repeats)
            for runtime, ms in (("torch", t_torch), ("onnxruntime", t_ort)):
                rows.append({"what": "network", "runtime": runtime, "batch": B, "ms": ms,
                             "ms_per_object": ms / B})
        n_obj = sum(len(d) for _, d in frames)
        for runtime in ("torch", "onnxruntime"):
            params = ({} if runtime == "torch" else
                      {"runtime": "onnxruntime", "onnx_file": str(files[1])})
            e = network_estimator(model, backend_params=params)

            def predict_all(e=e):
                for frame, dets in frames:
                    e.predict(frame, dets)

            ms = _ms(predict_all, max(1, repeats // 4), warmup=1)
            rows.append({"what": "predict", "runtime": runtime, "batch": "frame", "ms": ms,
                         "ms_per_object": ms / max(n_obj, 1)})
    return rows
