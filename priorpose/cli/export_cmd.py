"""``priorpose export``: a model's network as an ONNX or TorchScript file, checked against
PyTorch on rendered objects (docs/deploy.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="export a model's network to ONNX or TorchScript and check it",
        description="Write the PriorPose network of a model as an ONNX graph (for onnxruntime; "
                    "fixed batch, routing as inputs) or a TorchScript file (any batch), then "
                    "run it and PyTorch on the same rendered objects and report the largest "
                    "output difference (exit status 1 above --tolerance).")
    p.add_argument("--model", default="priorpose",
                   help="estimator preset or config whose backend has a network (priorpose, "
                        "default, ...), a model name (priorpose.cpu-small-v7; `priorpose "
                        "models`), or a checkpoint file/folder (default: priorpose)")
    p.add_argument("--format", dest="fmt", choices=("onnx", "torchscript"), required=True)
    p.add_argument("--out", default=None,
                   help="output file (default outputs/export/MODEL[-bN].onnx or MODEL.pt)")
    p.add_argument("--batch", type=int, default=1,
                   help="the ONNX graph's fixed batch size (default 1; TorchScript takes any)")
    p.add_argument("--check-data", default=None, metavar="DIR",
                   help="check on the first frames of this NOCS-format folder (GT masks), "
                        "e.g. data/synthnocs/val; default: frames rendered here")
    p.add_argument("--check-frames", type=int, default=2, help="frames to check on (default 2)")
    p.add_argument("--tolerance", type=float, default=None,
                   help="largest allowed absolute output difference (default 1e-4)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from priorpose.deploy import TOLERANCE, dataset_frames, export_model, rendered_frames
    from priorpose.errors import InvalidInputError

    if args.batch < 1:
        raise InvalidInputError(f"--batch must be >= 1, got {args.batch}")
    if args.check_frames < 1:
        raise InvalidInputError(f"--check-frames must be >= 1, got {args.check_frames}")
    out = args.out
    if out is None:
        p = Path(args.model)
        stem = p.stem if p.suffix in (".safetensors", ".yaml", ".yml", ".toml") else p.name
        out = (f"outputs/export/{stem}-b{args.batch}.onnx" if args.fmt == "onnx"
               else f"outputs/export/{stem}.pt")
    frames = (dataset_frames(args.check_data, args.check_frames) if args.check_data
              else rendered_frames(args.check_frames))
    tol = TOLERANCE if args.tolerance is None else args.tolerance
    path, check = export_model(args.model, args.fmt, out, args.batch, frames, tol)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.2f} MiB)")
    print(check.summary())
    if not check.ok:
        print(f"priorpose export: error: the export differs from PyTorch by {check.worst:.2e} "
              f"> {tol:g}", file=sys.stderr)
        return 1
    return 0
