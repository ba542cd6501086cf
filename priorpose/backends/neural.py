"""The neural pose backends: ``priorpose`` (joint), ``priorpose-serial``, ``priorpose-noprior``.

Each wraps a :class:`~priorpose.models.PriorPoseNet` of the matching variant, loaded from a
checkpoint (``priorpose.train.checkpoint.load_checkpoint``), and returns, besides the regressed
pose, the reconstructed canonical points (``ObjectPose.reconstruction``, not for ``noprior``),
the per-point NOCS and reliability (extras) and a second pose from a reliability-weighted
Umeyama fit of the NOCS correspondences.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from priorpose.backends.base import Backend, ObservationBatch
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.reconstruction import Reconstruction
from priorpose.errors import CheckpointError, ConfigError
from priorpose.models.export import (
    ONNX_OPSET,
    OnnxRuntimeNetwork,
    export_onnx,
    weights_fingerprint,
)
from priorpose.models.io import NetInputs
from priorpose.models.priorpose_net import PriorPoseNet, get_preset
from priorpose.models.registry import FAMILIES, create_network, family_of_variant
from priorpose.models.umeyama import umeyama_batched
from priorpose.observation import ObservationSpec

__all__ = ["NeuralBackend", "BACKEND_VARIANTS", "RUNTIMES", "build_network", "onnx_cache_path",
           "register_neural_backends"]

#: registered backend name -> model variant (the model families of the registry)
BACKEND_VARIANTS = FAMILIES
#: what runs the network: PyTorch, or its ONNX export in onnxruntime
RUNTIMES = ("torch", "onnxruntime")
#: batch of the ONNX graph the backend exports for itself: 1 runs a frame's objects one call
#: each, never paying for padding (a frame often has fewer objects than a larger graph batch)
ONNX_CACHE_BATCH = 1


class NeuralBackend(Backend):
    """Pose estimation with a trained :class:`PriorPoseNet`.

    Args:
        net: the network (its ``cfg.categories`` maps category names to ids).
        device: torch device string.
        name: the registered name, for messages.
        batch_size: objects per forward pass.
        pose_source: the pose returned, ``"regressor"`` or ``"umeyama"`` (see the factory).
        runtime: ``"torch"`` runs ``net``; ``"onnxruntime"`` runs its ONNX export
            (:class:`~priorpose.models.export.OnnxRuntimeNetwork`, CPU only), the same
            outputs to float rounding (docs/deploy.md).
        onnx_file: with ``runtime="onnxruntime"``: an ``.onnx`` file exported from ``net``'s
            weights (``priorpose export``); None exports ``net`` once into the cache
            (:func:`onnx_cache_path`) and reuses that file afterwards.
        outlier_factor: the mask-pixel outlier removal ``net`` was trained with (part of its
            :attr:`observation_spec`; None: off).
    """

    def __init__(self, net: PriorPoseNet, device: str = "cpu", name: str = "priorpose",
                 batch_size: int = 16, pose_source: str = "regressor", runtime: str = "torch",
                 onnx_file: str | Path | None = None, outlier_factor: float | None = None):
        if pose_source not in ("regressor", "umeyama"):
            raise ConfigError(f"pose_source {pose_source!r} is not valid. Valid: "
                              "['regressor', 'umeyama']")
        if runtime not in RUNTIMES:
            raise ConfigError(f"runtime {runtime!r} is not valid. Valid: {list(RUNTIMES)}")
        if onnx_file is not None and runtime != "onnxruntime":
            raise ConfigError(f"onnx_file is only read by runtime 'onnxruntime', not {runtime!r}")
        if runtime == "onnxruntime" and torch.device(device).type != "cpu":
            raise ConfigError(f"runtime 'onnxruntime' runs on the CPU; device {device!r} needs "
                              "runtime 'torch'")
        self.net = net.to(device).eval()
        self.device = torch.device(device)
        self.name = name
        self.batch_size = max(1, int(batch_size))
        self.pose_source = pose_source
        self.runtime = runtime
        self.onnx: OnnxRuntimeNetwork | None = (
            _onnx_network(self.net, onnx_file) if runtime == "onnxruntime" else None)
        self._observation = ObservationSpec(int(net.cfg.n_obs), int(net.cfg.crop_size),
                                            outlier_factor)

    @property
    def observation_spec(self) -> ObservationSpec:
        """What the network was trained on: ``n_obs`` points and ``crop_size`` crops of its
        config, and its training data's outlier removal (the estimator reads it)."""
        return self._observation

    @property
    def n_points(self) -> int:
        """``observation_spec.n_points``."""
        return self._observation.n_points

    @property
    def crop_size(self) -> int:
        """``observation_spec.crop_size``."""
        return self._observation.crop_size

    @torch.no_grad()
    def estimate(self, batch: ObservationBatch) -> list[ObjectPose]:
        """One pose per item; items of a category the model does not know get a failure."""
        cfg = self.net.cfg
        results: list[ObjectPose | None] = [None] * len(batch)
        known = []
        for i, cat in enumerate(batch.categories):
            if cat in cfg.categories:
                known.append(i)
            else:
                results[i] = ObjectPose.failure(
                    cat, PoseStatus.UNKNOWN_CATEGORY,
                    f"backend {self.name!r} was trained on {list(cfg.categories)}, not {cat!r}")
        for start in range(0, len(known), self.batch_size):
            chunk = known[start:start + self.batch_size]
            for i, pose in zip(chunk, self._run(batch.subset(chunk))):
                results[i] = pose
        return [r for r in results if r is not None]

    def network_inputs(self, batch: ObservationBatch) -> NetInputs:
        """The network's inputs for a batch of objects of known categories (on the device),
        with the prior resampled to ``cfg.n_prior`` points, None for ``noprior``
        (:class:`~priorpose.models.io.NetInputs`)."""
        cfg, dev = self.net.cfg, self.device
        prior = None
        if cfg.variant != "noprior":
            prior = torch.as_tensor(
                np.stack([p.resampled(cfg.n_prior) for p in batch.priors]), dtype=torch.float32,
                device=dev)
        return NetInputs(
            points=torch.as_tensor(batch.points, dtype=torch.float32, device=dev),
            crop=torch.as_tensor(batch.crops, device=dev).permute(0, 3, 1, 2).float() / 255.0,
            crop_index=torch.as_tensor(batch.crop_index, dtype=torch.long, device=dev),
            category_id=torch.tensor([cfg.categories.index(c) for c in batch.categories],
                                     dtype=torch.long, device=dev),
            prior=prior,
        )

    def _run(self, batch: ObservationBatch) -> list[ObjectPose]:
        inputs = self.network_inputs(batch)
        out = self.net(inputs) if self.onnx is None else self.onnx(inputs)
        fit = umeyama_batched(out.nocs, inputs.points, out.reliability)
        canon = out.model if out.model is not None else out.nocs
        extent = canon.amax(1) - canon.amin(1)
        size_u = fit.s.unsqueeze(-1) * extent / extent.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        poses = []
        for b in range(len(batch)):
            extras: dict[str, Any] = {
                "nocs": out.nocs[b].cpu().numpy(),
                "reliability": out.reliability[b].cpu().numpy(),
                "umeyama_pose": {"rotation": fit.R[b].cpu().tolist(),
                                 "translation": fit.t[b].cpu().tolist(),
                                 "size": size_u[b].cpu().tolist()},
            }
            reconstruction = (None if out.model is None
                              else Reconstruction(out.model[b].cpu().numpy(), self.name))
            regressed = {"rotation": out.rotation[b].double().cpu().numpy(),
                         "translation": out.translation[b].cpu().numpy(),
                         "size": out.size[b].cpu().numpy()}
            extras["regressed_pose"] = {k: v.tolist() for k, v in regressed.items()}
            main = regressed if self.pose_source == "regressor" else {
                k: np.asarray(v, dtype=np.float64) for k, v in extras["umeyama_pose"].items()}
            poses.append(ObjectPose(
                category=batch.categories[b], rotation=main["rotation"],
                translation=main["translation"], size=main["size"],
                score=float(batch.detections[b].score) if batch.detections else 1.0,
                extras=extras, reconstruction=reconstruction))
        return poses


def onnx_cache_path(net: PriorPoseNet, batch_size: int = ONNX_CACHE_BATCH) -> Path:
    """Where the backend keeps its own ONNX export of ``net``: the priorpose cache folder
    (``$PRIORPOSE_CACHE_DIR``, else ``~/.cache/priorpose``), ``onnx/``, named by the weights'
    fingerprint, the batch, the opset and the torch version (a new torch exports anew)."""
    from priorpose.data.sample_cache import default_cache_dir

    tag = f"{weights_fingerprint(net)[:16]}-b{batch_size}-opset{ONNX_OPSET}-torch{torch.__version__}"
    return default_cache_dir() / "onnx" / f"priorpose-{tag}.onnx"


def _onnx_network(net: PriorPoseNet, onnx_file: str | Path | None) -> OnnxRuntimeNetwork:
    """``onnx_file`` (checked to hold ``net``'s weights), or the cached export of ``net``."""
    import os
    import tempfile

    if onnx_file is None:
        path = onnx_cache_path(net)
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            os.close(fd)
            try:
                export_onnx(net.to("cpu"), tmp, ONNX_CACHE_BATCH)
                os.replace(tmp, path)
            finally:
                Path(tmp).unlink(missing_ok=True)
        return OnnxRuntimeNetwork(path)
    onnx = OnnxRuntimeNetwork(onnx_file)
    if onnx.info.config != net.cfg or onnx.info.weights_sha256 != weights_fingerprint(net):
        raise CheckpointError(
            f"{onnx_file} was not exported from this backend's weights (its fingerprint "
            f"{onnx.info.weights_sha256[:12]}, the checkpoint's {weights_fingerprint(net)[:12]}): "
            "export the checkpoint in use with `priorpose export`, or omit onnx_file")
    return onnx


def build_network(config: dict[str, Any], context: Any = None) -> PriorPoseNet:
    """A network from a checkpoint's config: either the run config (its ``model`` section) or a
    model config dict (:func:`~priorpose.models.registry.create_network`; its image encoder
    comes from the plugin registry)."""
    return create_network(config, context)


def _make_factory(name: str, variant: str):
    def factory(context: Any, *, preset: str = "cpu-small", random_init: bool = False,
                batch_size: int = 16, pose_source: str = "regressor", runtime: str = "torch",
                onnx_file: str | None = None) -> NeuralBackend:
        """Build from ``context.checkpoint``; ``random_init=True`` (smoke tests only) builds an
        untrained ``preset`` network when no checkpoint is given. ``pose_source``: the pose
        returned, ``"regressor"`` (the paper's deep pose regressor) or ``"umeyama"`` (the
        reliability-weighted similarity fit of the NOCS correspondences); the other one is kept
        in the extras (``regressed_pose`` / ``umeyama_pose``). ``runtime``: ``"torch"`` or
        ``"onnxruntime"`` (the network's ONNX export, ``onnx_file`` or exported once into the
        cache; CPU only; docs/deploy.md)."""
        ckpt: Path | None = getattr(context, "checkpoint", None)
        device = getattr(context, "device", "cpu")
        if ckpt is None:
            if not random_init:
                raise CheckpointError(
                    f"backend {name!r} needs trained weights: pass a checkpoint (train one with "
                    "`priorpose train`), or random_init=True for an untrained smoke-test model")
            torch.manual_seed(int(getattr(context, "seed", 0)))
            net = PriorPoseNet(get_preset(preset).replace(variant=variant))
            return NeuralBackend(net, device, name, batch_size, pose_source, runtime, onnx_file)
        from priorpose.models.registry import observation_spec_of
        from priorpose.train.checkpoint import load_checkpoint, load_state_dict_into

        state, config = load_checkpoint(ckpt)
        try:
            net = build_network(config, context)
        except ConfigError as e:
            raise CheckpointError(f"checkpoint {ckpt} has an unusable model config: {e}") from e
        if net.cfg.variant != variant:
            raise CheckpointError(f"checkpoint {ckpt} holds a {net.cfg.variant!r} model; backend "
                                  f"{name!r} needs {variant!r} (use backend "
                                  f"{family_of_variant(net.cfg.variant)!r})")
        load_state_dict_into(net, state, source=f"checkpoint {ckpt}")
        observation = observation_spec_of(config)
        return NeuralBackend(net, device, name, batch_size, pose_source, runtime, onnx_file,
                             observation.outlier_factor)

    factory.__name__ = f"{name.replace('-', '_')}_backend"
    return factory


_DESCRIPTIONS = {
    "priorpose": "PriorPose: joint NOCS + deformation + pose with the seeded transformer",
    "priorpose-serial": "ablation: deform the prior first, then align on the detached result",
    "priorpose-noprior": "ablation: observation stream only (no prior tokens, no deformation)",
}


def register_neural_backends(registry: Any) -> None:
    """Register the three neural backends with ``registry.register(name, factory, description=)``."""
    for name, variant in BACKEND_VARIANTS.items():
        registry.register(name, _make_factory(name, variant), description=_DESCRIPTIONS[name])
