"""The PriorPose network as a file: ONNX (run by onnxruntime) and TorchScript (run by libtorch).

Both formats hold the whole network, routing included: the farthest-point seeds, ball queries,
kNN gates and geometry-quality scores of PointNet++ and the seeded transformer are computed
inside the graph from the input points, as :meth:`PriorPoseNet.forward` computes them. They
depend on the points only (never on learned features) and every op they use has an ONNX
equivalent (the FPS loop of ``k`` steps is unrolled, its length fixed by the config), so the
file needs no Python on the side and gives the same neighbourhoods as PyTorch.

Convention: the boundary is positional tensors, in this order (``B`` objects, ``N =
cfg.n_obs`` points, ``M = cfg.n_prior`` prior points, ``S = cfg.crop_size``):

======================  ===============  ===========================================
input                   shape, dtype     meaning
======================  ===============  ===========================================
``points``              (B, N, 3) f32    observed points, camera frame, metres
``crop``                (B, 3, S, S) f32 RGB crop in [0, 1]
``crop_index``          (B, N) i64       ``row * S + col`` of each point in the crop
``category_id``         (B,) i64         index into ``cfg.categories``
``prior``               (B, M, 3) f32    category prior, NOCS (not for ``noprior``)
======================  ===============  ===========================================

outputs: ``nocs`` (B, N, 3), ``reliability`` (B, N) in [0, 1], ``model`` (B, M, 3) NOCS (not
for ``noprior``), ``rotation`` (B, 3, 3) NOCS to camera, ``translation`` (B, 3) m, ``size``
(B, 3) m: :meth:`PriorPoseNet.forward`'s outputs, unchanged. ONNX graphs have a fixed batch
``B`` (the ``batch_size`` of :func:`export_onnx`; :class:`OnnxRuntimeNetwork` splits and pads
other batches); TorchScript files take any ``B``. ONNX drops an input the graph does not read
(``category_id`` when the prior tokens share one table, ``n_categories == 1``).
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
from priorpose.models.priorpose_net import ModelConfig, PriorPoseNet

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "ONNX_OPSET",
    "EXPORT_FORMATS",
    "ExportInfo",
    "NetworkBoundary",
    "boundary_names",
    "example_inputs",
    "weights_fingerprint",
    "export_network",
    "export_onnx",
    "export_torchscript",
    "read_export_info",
    "OnnxRuntimeNetwork",
    "load_torchscript",
]

INPUT_NAMES = ("points", "crop", "crop_index", "category_id", "prior")
OUTPUT_NAMES = ("nocs", "reliability", "model", "rotation", "translation", "size")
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


def example_inputs(cfg: ModelConfig, batch: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random network inputs of the config's sizes (tracing, exporting, timing).

    ``points`` is a 5 cm Gaussian blob 0.7 m in front of the camera; the other inputs are
    uniform over their ranges. Deterministic for a ``seed``.
    """
    gen = torch.Generator().manual_seed(seed)
    N, M, S = cfg.n_obs, cfg.n_prior, cfg.crop_size
    pts = torch.randn(batch, N, 3, generator=gen) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    return {"points": pts, "crop": torch.rand(batch, 3, S, S, generator=gen),
            "crop_index": torch.randint(0, S * S, (batch, N), generator=gen),
            "prior": torch.randn(batch, M, 3, generator=gen) * 0.2,
            "category_id": torch.randint(0, len(cfg.categories), (batch,), generator=gen)}


class NetworkBoundary(nn.Module):
    """:class:`PriorPoseNet` with positional tensors in and out, the form a graph file needs.

    ``forward(points, crop, crop_index, category_id[, prior])`` returns the tuple of
    :func:`boundary_names`' outputs; the values are ``net``'s own.
    """

    def __init__(self, net: PriorPoseNet):
        super().__init__()
        self.net = net
        self.input_names, self.output_names = boundary_names(net.cfg)

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net(dict(zip(self.input_names, tensors)))
        return tuple(out[k] for k in self.output_names)  # type: ignore[misc]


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


def _info(net: PriorPoseNet, fmt: str, batch_size: int | None) -> ExportInfo:
    from priorpose import __version__

    ins, outs = boundary_names(net.cfg)
    return ExportInfo(fmt, net.cfg, weights_fingerprint(net), batch_size, ins, outs,
                      torch.__version__, __version__)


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
    """Write ``net`` as an ONNX graph with a fixed batch (opset :data:`ONNX_OPSET`).

    Uses the ``torch.export``-based exporter; the onnxscript graph optimizer is not run (it
    folds ``x + 1e-8`` into ``x``, which turns the ``1 / (d + eps)`` weights of
    :func:`~priorpose.models.ops.three_nn_interpolate` into ``inf`` where ``d = 0``);
    onnxruntime optimizes the graph itself when it loads it. Takes about a minute for the
    ``cpu-small`` network on 2 cores.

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
    wrapper = NetworkBoundary(net).eval()
    x = example_inputs(net.cfg, batch_size)
    args = tuple(x[k] for k in wrapper.input_names)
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
    entry.key, entry.value = _META_KEY, _info(net, "onnx", batch_size).to_json()
    onnx.save_model(model, str(path))
    return path


def export_torchscript(net: PriorPoseNet, path: str | Path) -> Path:
    """Write ``net`` as a traced TorchScript module (``torch.jit.load``, libtorch).

    The trace takes any batch size ``B`` (its shapes are read at run time); ``N``, ``M`` and
    ``S`` are those of the config. The export metadata is the file's extra file
    ``priorpose`` (:func:`read_export_info`).
    """
    net = _prepare(net)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = NetworkBoundary(net).eval()
    x = example_inputs(net.cfg, 2)
    args = tuple(x[k] for k in wrapper.input_names)
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        # TracerWarnings: shape checks and min(...) of sizes become constants of the trace,
        # which is right for a network of fixed N, M and S
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(wrapper, args, check_trace=False)
    torch.jit.save(traced, str(path),
                   _extra_files={_META_KEY: _info(net, "torchscript", None).to_json()})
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

    ``net(batch)`` takes the dict of tensors :meth:`PriorPoseNet.forward` takes and returns
    the same dict of CPU tensors. Batches of another size than the graph's are split into
    chunks of the graph's batch, the last one padded by repeating its last object (objects
    never interact in the network, so padding changes no result).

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

    def __call__(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor | None]:
        missing = [k for k in self._feeds if k not in batch]
        if missing:
            raise InvalidInputError(f"batch lacks {missing}; it has {sorted(batch)}")
        arrays = {k: batch[k].detach().cpu().numpy() for k in self._feeds}
        B = len(arrays[self._feeds[0]])
        for k, a in arrays.items():
            if len(a) != B:
                raise ShapeError(f"batch[{k!r}] has {len(a)} items, batch[{self._feeds[0]!r}] {B}")
        cfg, G = self.cfg, self.batch_size
        want = {"points": (cfg.n_obs, 3), "crop": (3, cfg.crop_size, cfg.crop_size),
                "crop_index": (cfg.n_obs,), "prior": (cfg.n_prior, 3), "category_id": ()}
        for k, a in arrays.items():
            if a.shape[1:] != want[k]:
                raise ShapeError(f"the exported graph takes {k} (B, {', '.join(map(str, want[k]))})"
                                 f", got {tuple(a.shape)}")
        if "category_id" in arrays and cfg.n_categories > 1:  # as PriorTokenizer checks: the
            ids = arrays["category_id"]                      # graph's one-hot gives a wrong id
            if ids.size and (ids.min() < 0 or ids.max() >= cfg.n_categories):  # a zero row
                raise InvalidInputError(f"category_id must be in [0, {cfg.n_categories}), "
                                        f"got {ids.tolist()}")
        dtypes = {"crop_index": np.int64, "category_id": np.int64}
        arrays = {k: np.ascontiguousarray(a, dtype=dtypes.get(k, np.float32))
                  for k, a in arrays.items()}
        chunks: list[list[np.ndarray]] = []
        for start in range(0, B, G):
            n = min(G, B - start)
            feed = {}
            for k, a in arrays.items():
                part = a[start:start + n]
                if n < G:
                    part = np.concatenate([part, np.repeat(part[-1:], G - n, axis=0)])
                feed[k] = part
            chunks.append([o[:n] for o in self.session.run(self._outputs, feed)])
        outs: dict[str, torch.Tensor | None] = {
            name: torch.from_numpy(np.concatenate([c[i] for c in chunks]))
            for i, name in enumerate(self._outputs)}
        outs.setdefault("model", None)
        return outs


def load_torchscript(path: str | Path) -> tuple[torch.jit.ScriptModule, ExportInfo]:
    """A TorchScript export and its metadata; call it with the inputs in
    ``info.inputs`` order."""
    info = read_export_info(path)
    if info.format != "torchscript":
        raise CheckpointError(f"{path} is a {info.format} export, not TorchScript")
    return torch.jit.load(str(path), map_location="cpu"), info
