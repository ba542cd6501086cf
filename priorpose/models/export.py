"""The PriorPose network as a file: ONNX (run by onnxruntime) and TorchScript (run by libtorch).

Where the routing is computed. The network's neighbourhoods (PointNet++'s farthest-point
centres, ball groups and interpolation neighbours; the seeded transformer's seeds, kNN mask and
geometry-quality scores: :class:`~priorpose.models.priorpose_net.NetRouting`) are discrete
choices made from the input points alone. A TorchScript file runs PyTorch's own kernels, so it
keeps the routing inside its graph and makes the same choices (its outputs equal PyTorch's
bit for bit). An ONNX graph run by onnxruntime computes distances with other kernels, whose last
bits differ: a point within about ``1e-6`` of a ball radius or a kNN tie then lands in another
neighbourhood, which moves a few points' NOCS by up to ``5e-4`` (1 object in 8 of SynthNOCS val
with the routing inside the graph). So the ONNX graph takes the routing as inputs, computed by
PyTorch's code (:func:`~priorpose.models.priorpose_net.network_routing`, parameter-free,
:class:`OnnxRuntimeNetwork` does it), and holds everything learned: its outputs equal PyTorch's
to float rounding (below ``1e-4``; docs/deploy.md). The ``serial`` variant's second pass routes
on the network's own output, so that one stays inside the graph.

Convention: a graph file's boundary is positional tensors: the fields of
:class:`~priorpose.models.io.NetInputs` in, those of :class:`~priorpose.models.io.NetOutputs`
out, in their declaration order (``B`` objects, ``N = cfg.n_obs`` points, ``M = cfg.n_prior``
prior points, ``S = cfg.crop_size``); :class:`NetworkBoundary` is the thin wrapper between
the two:

======================  ===============  ===========================================
input                   shape, dtype     meaning
======================  ===============  ===========================================
``points``              (B, N, 3) f32    observed points, camera frame, metres
``crop``                (B, 3, S, S) f32 RGB crop in [0, 1]
``crop_index``          (B, N) i64       ``row * S + col`` of each point in the crop
``category_id``         (B,) i64         index into ``cfg.categories``
``prior``               (B, M, 3) f32    category prior, NOCS (not for ``noprior``)
======================  ===============  ===========================================

then, ONNX only, the routing tensors of :func:`routing_names` (:func:`routing_tensors`).
Outputs: ``nocs`` (B, N, 3), ``reliability`` (B, N) in [0, 1], ``model`` (B, M, 3) NOCS (not
for ``noprior``), ``rotation`` (B, 3, 3) NOCS to camera, ``translation`` (B, 3) m, ``size``
(B, 3) m: :meth:`PriorPoseNet.forward`'s outputs, unchanged. :class:`OnnxRuntimeNetwork` takes
and returns the typed records again, so it is called like the network. ONNX graphs have a fixed batch
``B`` (the ``batch_size`` of :func:`export_onnx`; :class:`OnnxRuntimeNetwork` splits and pads
other batches); TorchScript files take any ``B``. ONNX drops an input the graph does not read.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from priorpose.errors import CheckpointError, ConfigError, InvalidInputError, ShapeError
from priorpose.models.io import NetInputs, NetOutputs
from priorpose.models.pointnet2 import GeometryRouting
from priorpose.models.priorpose_net import ModelConfig, NetRouting, PriorPoseNet, network_routing
from priorpose.models.transformer import SeedRouting

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "ONNX_OPSET",
    "EXPORT_FORMATS",
    "ExportInfo",
    "NetworkBoundary",
    "boundary_names",
    "routing_names",
    "routing_tensors",
    "routing_from_tensors",
    "example_inputs",
    "weights_fingerprint",
    "export_network",
    "export_onnx",
    "export_torchscript",
    "read_export_info",
    "OnnxRuntimeNetwork",
    "load_torchscript",
]

#: the graph inputs before the routing: :class:`NetInputs`' fields, in order
INPUT_NAMES: tuple[str, ...] = NetInputs._fields
#: the graph outputs: :class:`NetOutputs`' fields, in order
OUTPUT_NAMES: tuple[str, ...] = NetOutputs._fields
#: ONNX opset of the exported graphs (onnxruntime >= 1.14 runs it).
ONNX_OPSET = 18
EXPORT_FORMATS = ("onnx", "torchscript")
_META_KEY = "priorpose"  # ONNX metadata_props key / TorchScript extra file name


def boundary_names(cfg: ModelConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(input names, output names)`` of a network of this config (see the module table)."""
    if cfg.variant == "noprior":
        return (tuple(n for n in INPUT_NAMES if n != "prior"),
                tuple(n for n in OUTPUT_NAMES if n != "model"))
    return INPUT_NAMES, OUTPUT_NAMES


def routing_names(cfg: ModelConfig) -> tuple[str, ...]:
    """Names of the routing tensors of a network of this config, in input order."""
    n1, n2 = len(cfg.pn2_radii[0]), len(cfg.pn2_radii[1])
    names = ["sa1_centres", *(f"sa1_group{i}" for i in range(n1)), "sa2_centres",
             *(f"sa2_group{i}" for i in range(n2)), "fp2_neighbours", "fp1_neighbours"]
    if cfg.fusion == "seeded":
        names += ["seed_obs"] + (["seed_prior"] if cfg.variant != "noprior" else []) + [
            "seed_allowed", "seed_q_tokens", "seed_q_seeds"]
    return tuple(names)


def routing_tensors(routing: NetRouting) -> dict[str, torch.Tensor]:
    """The routing as named tensors (:func:`routing_names`; int64 indices, bool mask, float
    scores)."""
    g, r = routing.geometry, routing.seeds
    out = {"sa1_centres": g.centres1, **{f"sa1_group{i}": t for i, t in enumerate(g.groups1)},
           "sa2_centres": g.centres2, **{f"sa2_group{i}": t for i, t in enumerate(g.groups2)},
           "fp2_neighbours": g.up2, "fp1_neighbours": g.up1}
    if r is not None:
        out["seed_obs"] = r.seed_obs
        if r.seed_prior is not None:
            out["seed_prior"] = r.seed_prior
        out.update(seed_allowed=r.allowed, seed_q_tokens=r.q_tokens, seed_q_seeds=r.q_seeds)
    return out


def routing_from_tensors(cfg: ModelConfig, tensors: Mapping[str, torch.Tensor]) -> NetRouting:
    """Inverse of :func:`routing_tensors`."""
    n1, n2 = len(cfg.pn2_radii[0]), len(cfg.pn2_radii[1])
    g = GeometryRouting(tensors["sa1_centres"], tuple(tensors[f"sa1_group{i}"] for i in range(n1)),
                        tensors["sa2_centres"], tuple(tensors[f"sa2_group{i}"] for i in range(n2)),
                        tensors["fp2_neighbours"], tensors["fp1_neighbours"])
    seeds = None
    if cfg.fusion == "seeded":
        seeds = SeedRouting(tensors["seed_obs"], tensors.get("seed_prior"),
                            tensors["seed_allowed"], tensors["seed_q_tokens"],
                            tensors["seed_q_seeds"])
    return NetRouting(g, seeds)


def example_inputs(cfg: ModelConfig, batch: int = 1, seed: int = 0,
                   generator: torch.Generator | None = None) -> NetInputs:
    """Random network inputs of the config's sizes (tracing, exporting, timing).

    ``points`` is a 5 cm Gaussian blob 0.7 m in front of the camera; the other inputs are
    uniform over their ranges (a prior even for ``noprior``, which ignores it). Deterministic
    for a ``seed``, or drawn from ``generator``.
    """
    gen = generator if generator is not None else torch.Generator().manual_seed(seed)
    N, M, S = cfg.n_obs, cfg.n_prior, cfg.crop_size
    pts = torch.randn(batch, N, 3, generator=gen) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    crop = torch.rand(batch, 3, S, S, generator=gen)
    crop_index = torch.randint(0, S * S, (batch, N), generator=gen)
    prior = torch.randn(batch, M, 3, generator=gen) * 0.2
    category_id = torch.randint(0, len(cfg.categories), (batch,), generator=gen)
    return NetInputs(pts, crop, crop_index, category_id, prior)


def _boundary_tensors(net: PriorPoseNet, x: NetInputs, routing_inputs: bool
                      ) -> tuple[torch.Tensor, ...]:
    """``x`` (and, with ``routing_inputs``, its routing) as :class:`NetworkBoundary`'s
    positional inputs."""
    named: dict[str, Any] = x._asdict()
    if routing_inputs:
        named.update(routing_tensors(network_routing(net.cfg, x.points, x.prior)))
    ins = boundary_names(net.cfg)[0] + (routing_names(net.cfg) if routing_inputs else ())
    return tuple(named[k] for k in ins)


class NetworkBoundary(nn.Module):
    """:class:`PriorPoseNet` with positional tensors in and out, the form a graph file needs.

    ``forward(points, crop, crop_index, category_id[, prior][, *routing])`` returns the tuple
    of :func:`boundary_names`' outputs; the values are ``net``'s own. With
    ``routing_inputs=True`` the routing tensors (:func:`routing_names`) follow the inputs and
    the network uses them instead of computing its routing.
    """

    def __init__(self, net: PriorPoseNet, routing_inputs: bool = False):
        super().__init__()
        self.net = net
        self.routing_inputs = routing_inputs
        ins, self.output_names = boundary_names(net.cfg)
        self.input_names = ins + (routing_names(net.cfg) if routing_inputs else ())

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        named = dict(zip(self.input_names, tensors))
        routing = routing_from_tensors(self.net.cfg, named) if self.routing_inputs else None
        out = self.net(NetInputs(**{k: named[k] for k in INPUT_NAMES if k in named}), routing)
        return tuple(getattr(out, k) for k in self.output_names)


def weights_fingerprint(net: nn.Module) -> str:
    """SHA-256 over the network's state (names, dtypes, shapes, values), hex.

    Identifies the weights an export was made from, whatever file they were loaded from.
    """
    h = hashlib.sha256()
    for name, t in sorted(net.state_dict().items()):
        t = t.detach().to("cpu").contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}\n".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class ExportInfo:
    """What an exported file records about itself.

    Attributes:
        format: ``"onnx"`` or ``"torchscript"``.
        config: the network's architecture.
        weights_sha256: :func:`weights_fingerprint` of the exported network.
        batch_size: the ONNX graph's fixed batch; None for TorchScript (any batch).
        inputs: input names in order (the graph's own may omit unread ones).
        outputs: output names in order.
        torch_version: the torch that exported it.
        priorpose_version: the priorpose that exported it.
    """

    format: str
    config: ModelConfig
    weights_sha256: str
    batch_size: int | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    torch_version: str
    priorpose_version: str

    def to_json(self) -> str:
        return json.dumps({"format": self.format, "config": self.config.to_dict(),
                           "weights_sha256": self.weights_sha256, "batch_size": self.batch_size,
                           "inputs": list(self.inputs), "outputs": list(self.outputs),
                           "torch_version": self.torch_version,
                           "priorpose_version": self.priorpose_version}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str) -> ExportInfo:
        try:
            d = json.loads(text)
            return cls(d["format"], ModelConfig.from_dict(d["config"]), d["weights_sha256"],
                       d["batch_size"], tuple(d["inputs"]), tuple(d["outputs"]),
                       d["torch_version"], d["priorpose_version"])
        except (ValueError, KeyError, TypeError, ConfigError) as e:
            raise CheckpointError(f"{source} has unreadable priorpose export metadata: {e}") from e


def _info(net: PriorPoseNet, fmt: str, batch_size: int | None,
          inputs: tuple[str, ...]) -> ExportInfo:
    from priorpose import __version__

    return ExportInfo(fmt, net.cfg, weights_fingerprint(net), batch_size, inputs,
                      boundary_names(net.cfg)[1], torch.__version__, __version__)


def _needs(module: str, what: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ConfigError(f"{what} needs the {module} package: pip install 'priorpose[export]'"
                          ) from e


def _onnx_translations() -> dict[Any, Any]:
    """ONNX for the aten ops the exporter's library lacks: ``sort(stable=True)`` (used by
    :func:`~priorpose.models.ops.knn` and ``quantile``) is ``TopK`` over the whole axis, which
    ONNX defines as stable (equal values keep index order)."""
    from onnxscript import opset18 as op

    def sort_stable(self, *, stable=None, dim: int = -1, descending: bool = False):
        n = op.Reshape(op.Gather(op.Shape(self), dim, axis=0), op.Constant(value_ints=[1]))
        return op.TopK(self, n, axis=dim, largest=descending, sorted=True)

    return {torch.ops.aten.sort.stable: sort_stable}


def _prepare(net: PriorPoseNet) -> PriorPoseNet:
    if not isinstance(net, PriorPoseNet):
        raise InvalidInputError(f"can only export a PriorPoseNet, got {type(net).__name__}")
    if next(net.parameters()).device.type != "cpu":
        raise InvalidInputError("export from a CPU network (net.to('cpu')): the files are "
                                "device-independent")
    return net.eval()


def export_onnx(net: PriorPoseNet, path: str | Path, batch_size: int = 1) -> Path:
    """Write ``net`` as an ONNX graph with a fixed batch (opset :data:`ONNX_OPSET`) that takes
    the routing as inputs (module docstring).

    Uses the ``torch.export``-based exporter; the onnxscript graph optimizer is not run (it
    folds ``x + 1e-8`` into ``x``, which turns the ``1 / (d + eps)`` weights of
    :func:`~priorpose.models.ops.three_nn_interpolate` into ``inf`` where ``d = 0``);
    onnxruntime optimizes the graph itself when it loads it. Slow (``torch.export`` traces the
    whole network symbolically): a one-off cost, which the backend caches.

    Args:
        net: the network, on the CPU.
        path: the ``.onnx`` file (weights inside; a folder is created).
        batch_size: ``B`` of every input and output.

    Returns:
        ``path``; its metadata (:func:`read_export_info`) records the config, the weights'
        fingerprint and the batch.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InvalidInputError(f"batch_size must be a positive integer, got {batch_size!r}")
    net = _prepare(net)
    _needs("onnxscript", "ONNX export")
    onnx = _needs("onnx", "ONNX export")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = NetworkBoundary(net, routing_inputs=True).eval()
    args = _boundary_tensors(net, example_inputs(net.cfg, batch_size), routing_inputs=True)
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._export")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:  # the exporter logs a line per missing optional package and per step
        lg.setLevel(logging.ERROR)
    try:
        with torch.no_grad():
            program = torch.onnx.export(
                wrapper, args, None, dynamo=True, opset_version=ONNX_OPSET, optimize=False,
                verbose=False, input_names=list(wrapper.input_names),
                output_names=list(wrapper.output_names),
                custom_translation_table=_onnx_translations())
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
    model = program.model_proto
    entry = model.metadata_props.add()
    entry.key, entry.value = _META_KEY, _info(net, "onnx", batch_size, wrapper.input_names).to_json()
    onnx.save_model(model, str(path))
    return path


def export_torchscript(net: PriorPoseNet, path: str | Path) -> Path:
    """Write ``net`` as a traced TorchScript module (``torch.jit.load``, libtorch), routing
    inside (module docstring).

    The trace takes any batch size ``B`` (its shapes are read at run time); ``N``, ``M`` and
    ``S`` are those of the config. The export metadata is the file's extra file
    ``priorpose`` (:func:`read_export_info`).
    """
    net = _prepare(net)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = NetworkBoundary(net).eval()
    args = _boundary_tensors(net, example_inputs(net.cfg, 2), routing_inputs=False)
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        # TracerWarnings: shape checks and min(...) of sizes become constants of the trace,
        # which is right for a network of fixed N, M and S
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(wrapper, args, check_trace=False)
    info = _info(net, "torchscript", None, wrapper.input_names)
    torch.jit.save(traced, str(path), _extra_files={_META_KEY: info.to_json()})
    return path


def export_network(net: PriorPoseNet, path: str | Path, fmt: str, batch_size: int = 1) -> Path:
    """:func:`export_onnx` (``fmt="onnx"``, fixed ``batch_size``) or
    :func:`export_torchscript` (``fmt="torchscript"``, any batch)."""
    if fmt == "onnx":
        return export_onnx(net, path, batch_size)
    if fmt == "torchscript":
        return export_torchscript(net, path)
    raise ConfigError(f"export format {fmt!r} is not valid. Valid: {list(EXPORT_FORMATS)}")


def read_export_info(path: str | Path) -> ExportInfo:
    """The metadata of an ``.onnx`` or TorchScript file written by this module.

    Raises:
        CheckpointError: missing file, or a file without priorpose metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"exported model {path} does not exist")
    if _is_zip(path):
        extra = {_META_KEY: ""}
        try:
            torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        except RuntimeError as e:
            raise CheckpointError(f"{path} is not a TorchScript file: {e}") from e
        if not extra[_META_KEY]:
            raise CheckpointError(f"{path} has no priorpose export metadata: export it with "
                                  "`priorpose export`")
        return ExportInfo.from_json(extra[_META_KEY], str(path))
    onnx = _needs("onnx", "reading an ONNX file")
    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as e:  # onnx raises DecodeError and others for a file that is not ONNX
        raise CheckpointError(f"{path} is not an ONNX file: {type(e).__name__}: {e}") from e
    meta = {p.key: p.value for p in model.metadata_props}
    if _META_KEY not in meta:
        raise CheckpointError(f"{path} has no priorpose export metadata: export it with "
                              "`priorpose export`")
    return ExportInfo.from_json(meta[_META_KEY], str(path))


def _is_zip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == b"PK\x03\x04"


class OnnxRuntimeNetwork:
    """An exported ONNX network run by onnxruntime, called like :class:`PriorPoseNet`.

    ``net(inputs)`` takes the :class:`NetInputs` :meth:`PriorPoseNet.forward` takes and
    returns its :class:`NetOutputs`, as CPU tensors. The routing is computed by PyTorch
    (:func:`~priorpose.models.priorpose_net.network_routing`) and fed to the graph. Batches
    of another size than the graph's are split into chunks of the graph's batch, the last one
    padded by repeating its last object (objects never interact in the network, so padding
    changes no result).

    Args:
        path: an ``.onnx`` file from :func:`export_onnx`.
        threads: onnxruntime intra-op threads; None takes torch's (``torch.get_num_threads``,
            which follows ``OMP_NUM_THREADS``), so both runtimes use the same cores.
    """

    def __init__(self, path: str | Path, threads: int | None = None):
        ort = _needs("onnxruntime", "runtime 'onnxruntime'")
        self.path = Path(path)
        self.info = read_export_info(self.path)
        if self.info.format != "onnx" or self.info.batch_size is None:
            raise CheckpointError(f"{self.path} is a {self.info.format} export, not ONNX")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads or torch.get_num_threads())
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3  # warnings about constant folding are not the user's
        # idle intra-op threads sleep instead of spinning: spinning ones take the cores from
        # the rest of `predict` (observation, refiner) and from a PyTorch network beside it
        # (docs/deploy.md)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(str(self.path), opts,
                                            providers=["CPUExecutionProvider"])
        self._feeds = [i.name for i in self.session.get_inputs()]
        self._outputs = [o.name for o in self.session.get_outputs()]

    @property
    def cfg(self) -> ModelConfig:
        """The architecture the graph was exported from."""
        return self.info.config

    @property
    def batch_size(self) -> int:
        """The graph's fixed batch."""
        return int(self.info.batch_size)  # type: ignore[arg-type]

    def __call__(self, inputs: NetInputs) -> NetOutputs:
        cfg, G = self.cfg, self.batch_size
        if not isinstance(inputs, NetInputs):
            raise InvalidInputError(f"the exported network takes a NetInputs "
                                    f"(priorpose.models.io), got {type(inputs).__name__}")
        names = boundary_names(cfg)[0]
        if "prior" in names and inputs.prior is None:
            raise InvalidInputError(f"variant {cfg.variant!r} needs inputs.prior")
        x = {k: getattr(inputs, k).detach().cpu() for k in names}
        B = len(x["points"])
        S = cfg.crop_size
        want = {"points": (B, cfg.n_obs, 3), "crop": (B, 3, S, S), "crop_index": (B, cfg.n_obs),
                "category_id": (B,), "prior": (B, cfg.n_prior, 3)}
        for k, v in x.items():
            if tuple(v.shape) != want[k]:
                raise ShapeError(f"the exported network takes {k} {want[k]} here, got "
                                 f"{tuple(v.shape)}")
        ids = x["category_id"]
        if cfg.n_categories > 1 and B and (int(ids.min()) < 0 or int(ids.max()) >= cfg.n_categories):
            # PriorTokenizer's check (the graph's one-hot would give a wrong id a zero row)
            raise InvalidInputError(f"category_id must be in [0, {cfg.n_categories}), "
                                    f"got {ids.tolist()}")
        x.update(routing_tensors(network_routing(cfg, x["points"].float(), x.get("prior"))))
        arrays = {k: x[k].numpy() for k in self._feeds}
        arrays = {k: a if a.dtype in (np.int64, np.bool_) else a.astype(np.float32, copy=False)
                  for k, a in arrays.items()}
        chunks: list[list[np.ndarray]] = []
        for start in range(0, B, G):
            n = min(G, B - start)
            feed = {k: a[start:start + n] for k, a in arrays.items()}
            if n < G:  # pad with copies of the last object
                feed = {k: np.concatenate([a, np.repeat(a[-1:], G - n, axis=0)])
                        for k, a in feed.items()}
            chunks.append([o[:n] for o in self.session.run(self._outputs, feed)])
        outs: dict[str, torch.Tensor | None] = {
            name: torch.from_numpy(np.concatenate([c[i] for c in chunks]))
            for i, name in enumerate(self._outputs)}
        outs.setdefault("model", None)
        return NetOutputs(**outs)


def load_torchscript(path: str | Path) -> tuple[torch.jit.ScriptModule, ExportInfo]:
    """A TorchScript export and its metadata; call it with the inputs in
    ``info.inputs`` order."""
    info = read_export_info(path)
    if info.format != "torchscript":
        raise CheckpointError(f"{path} is a {info.format} export, not TorchScript")
    return torch.jit.load(str(path), map_location="cpu"), info
