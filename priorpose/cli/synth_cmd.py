"""``priorpose synth``: generate a synthetic NOCS-format dataset (SynthNOCS by default)."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth", help="render a synthetic NOCS-format dataset (deterministic, resumable)",
        description="Render frames into OUT/SPLIT in the NOCS layout. Without --seed/--frames "
        "the SynthNOCS recipe of the split is used (test: 300 frames, seed 2026).")
    p.add_argument("--out", required=True, help="dataset folder (the split goes to OUT/SPLIT)")
    p.add_argument("--split", choices=("train", "val", "test"), required=True)
    p.add_argument("--frames", type=int, default=None, help="number of frames")
    p.add_argument("--seed", type=int, default=None, help="dataset seed (default: SynthNOCS)")
    p.add_argument("--workers", type=int, default=1, help="processes")
    p.add_argument("--noise", choices=("default", "none", "heavy"), default="default",
                   help="depth-sensor noise model (default: the SynthNOCS one)")
    p.add_argument("--no-noise", action="store_true", help="exact depth (same as --noise none)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from priorpose.data.generate import generate
    from priorpose.data.synthnocs import SYNTHNOCS

    base = SYNTHNOCS[args.split]
    noise = "none" if args.no_noise else args.noise
    is_preset = args.seed in (None, base.seed) and noise == "default" and (
        args.frames in (None, base.frames) or args.split == "train")
    cfg = replace(base, frames=args.frames if args.frames is not None else base.frames,
                  seed=base.seed if args.seed is None else args.seed,
                  noise={"default": True, "none": False}.get(noise, noise))
    manifest = generate(args.out, cfg, workers=args.workers, progress=not args.quiet,
                        name="SynthNOCS" if is_preset else "custom")
    print(json.dumps({k: manifest[k] for k in ("name", "frames", "frames_complete", "instances",
                                               "per_category")}))
    return 0
