"""``priorpose train``, ``priorpose train-classifier`` and ``priorpose export-model``.

Multi-GPU / multi-node: ``torchrun --nproc_per_node G -m priorpose.cli.train_cmd --config ...``
(this module runs ``priorpose train`` when executed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "main"]


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train a PriorPose network from a config",
                       description="Train a PriorPose network (see docs/training.md).")
    p.add_argument("--config", required=True,
                   help="packaged config name (cpu-small, paper, ...) or a YAML path")
    p.add_argument("--out", default=None, help="run folder (default runs/CONFIG_NAME)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint (fresh if none)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop at this global step (the schedule still spans train.steps)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.lr=3e-4 (repeatable)")
    p.add_argument("--print-config", action="store_true", help="print the config and exit")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:

    from priorpose.train.config import load_run_config
    from priorpose.train.run import run_training

    cfg = load_run_config(args.config, args.overrides)
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2))
        return 0
    out = Path(args.out or f"runs/{cfg.name}")
    res = run_training(cfg, out, resume=args.resume, max_steps=args.max_steps,
                       device=args.device)
    losses = " ".join(f"{k}={v:.4f}" for k, v in res.last_losses.items())
    print(f"trained {cfg.name}: steps {res.start_step} -> {res.step}, "
          f"{res.samples_per_s:.2f} samples/s; {losses}")
    if res.last_checkpoint is not None:
        print(f"last checkpoint: {res.last_checkpoint}")
    return 0


def _add_classifier(sub) -> None:
    p = sub.add_parser("train-classifier", help="train the learned category classifier",
                       description="Train the category classifier on NOCS-format data. It "
                       "learns the categories of the data's class table (the NOCS ones, or "
                       "those of a categories.json, e.g. from `priorpose synth --meshes`).")
    p.add_argument("--data", action="append", required=True,
                   help="NOCS-format training folder (repeatable)")
    p.add_argument("--val", action="append", default=[], help="validation folder (repeatable)")
    p.add_argument("--out", required=True, help="output .safetensors file")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--priors", default=None,
                   help="folder of the categories' priors (.npz, `priorpose prior build`); "
                        "default: the shipped NOCS priors")
    p.set_defaults(func=_run_classifier)


def _run_classifier(args: argparse.Namespace) -> int:
    from priorpose.classify.model import ClassifierConfig, load_classifier
    from priorpose.classify.train import evaluate_classifier, train_classifier
    from priorpose.core.prior import CategoryPrior
    from priorpose.data.nocs_format import dataset_categories, list_frames
    from priorpose.data.samples import ObjectSampleDataset

    categories = dataset_categories([r for d in args.data for r in list_frames(d)])
    cfg = ClassifierConfig(categories=categories)
    priors = CategoryPrior.load_all(args.priors) if args.priors else None
    kw = dict(priors=priors, categories=cfg.categories, n_points=cfg.n_points,
              crop_size=cfg.crop_size)
    train = ObjectSampleDataset(args.data, **kw)
    path = train_classifier(train, args.out, cfg, steps=args.steps, batch_size=args.batch_size,
                            lr=args.lr, seed=args.seed, device=args.device)
    print(f"wrote {path}")
    if args.val:
        report = evaluate_classifier(load_classifier(path), ObjectSampleDataset(args.val, **kw))
        print(report)
    return 0


def _add_export(sub) -> None:
    p = sub.add_parser("export-model", help="write an inference checkpoint of a run",
                       description="Weights + config only (<= 20 MiB), with a .sha256 sidecar.")
    p.add_argument("run", help="run folder, checkpoint folder or weights file")
    p.add_argument("out", help="output .safetensors file")
    p.add_argument("--fp16", action="store_true", help="store weights as float16")
    p.add_argument("--name", default=None, metavar="FAMILY.TAG",
                   help="model name written into the header, e.g. priorpose.cpu-small-v7 "
                        "(default: the run's, e.g. priorpose.cpu-small)")
    p.set_defaults(func=_run_export)


def _run_export(args: argparse.Namespace) -> int:
    from priorpose.train.checkpoint import export_inference

    path = export_inference(args.run, args.out, fp16=args.fp16, name=args.name)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.2f} MiB)")
    return 0


def register(subparsers) -> None:
    """Add ``train``, ``train-classifier`` and ``export-model`` to the ``priorpose`` CLI."""
    _add_train(subparsers)
    _add_classifier(subparsers)
    _add_export(subparsers)


def main(argv: list[str] | None = None) -> int:
    """``priorpose train`` as a script (for ``torchrun -m priorpose.cli.train_cmd``)."""
    from priorpose.errors import PriorPoseError

    parser = argparse.ArgumentParser(prog="priorpose train")
    sub = parser.add_subparsers(dest="command")
    _add_train(sub)
    args = parser.parse_args(["train", *(argv if argv is not None else sys.argv[1:])])
    try:
        return _run_train(args)
    except PriorPoseError as e:
        print(f"priorpose train: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
