"""``priorpose recipe``: render SynthNOCS, train for a wall-clock budget, evaluate on val.

    priorpose recipe --out outputs/gpu8 --minutes 8 --config paper --device cuda --workers 16

See :mod:`priorpose.experiments.recipe` for what is written and how the budget is met.
"""

from __future__ import annotations

import argparse
import json

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    from priorpose.experiments.recipe import RecipeSettings, run_recipe

    info = run_recipe(RecipeSettings(
        out=args.out, minutes=args.minutes, config=args.config, device=args.device,
        train_frames=args.train_frames, val_frames=args.val_frames, workers=args.workers,
        probe_steps=args.probe_steps, overrides=tuple(args.overrides),
    ), progress=not args.quiet)
    print(json.dumps({k: info[k] for k in ("steps", "trained_steps", "train_samples_per_s",
                                           "train_s", "val")}, indent=2))
    print(f"wrote {args.out}/model.safetensors, {args.out}/report and {args.out}/recipe.json")
    return 0


def register(subparsers) -> None:
    """Add ``priorpose recipe`` to the CLI."""
    p = subparsers.add_parser(
        "recipe", help="render SynthNOCS, train for a time budget, evaluate (e.g. on a GPU box)",
        description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--minutes", type=float, default=8.0, help="training wall-clock budget")
    p.add_argument("--config", default="paper", help="training config (default paper)")
    p.add_argument("--device", default="cuda", help="cuda or cpu")
    p.add_argument("--train-frames", type=int, default=3000)
    p.add_argument("--val-frames", type=int, default=300,
                   help="the first N SynthNOCS val frames (300: all of val)")
    p.add_argument("--workers", type=int, default=16, help="processes for rendering and caching")
    p.add_argument("--probe-steps", type=int, default=30, help="steps timed to size the schedule")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="training-config override (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)
