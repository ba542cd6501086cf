"""``priorpose models``: list the named models (:mod:`priorpose.models.registry`)."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "models", help="list the named models (family.tag) and the state of their weights",
        description="List the registered models: name, family (the backend that runs it), "
                    "parameters, observation (points, crop), weights file (ok: present with "
                    "the release's SHA-256). With --show NAME, print one model's card.")
    p.add_argument("pattern", nargs="?", default="*",
                   help="fnmatch pattern of the names to list (default: all), e.g. '*cpu-small*'")
    p.add_argument("--show", metavar="NAME", default=None,
                   help="print every field of one model (network config, weights, classifier)")
    p.set_defaults(func=run)


def _weights(w) -> str:
    return "-" if w is None else f"{w.file} ({w.status()})"


def run(args: argparse.Namespace) -> int:
    from priorpose.models.registry import get_model, list_models

    if args.show is not None:
        m = get_model(args.show)
        enc, params = m.image_encoder
        print(f"{m.name}: {m.description}")
        print(f"  family (backend)  {m.family}")
        print(f"  parameters        {m.n_parameters() / 1e6:.2f} M")
        print(f"  observation       {m.observation.describe()}")
        print(f"  image encoder     {enc} {params}")
        for label, w in (("weights", m.weights), ("classifier", m.classifier)):
            print(f"  {label:<17} {_weights(w)}")
            if w is not None:
                print(f"  {'':<17} {w.path}  sha256 {w.sha256}")
        print("  network           " + ", ".join(f"{k}={v}" for k, v in m.network.to_dict().items()))
        return 0
    names = list_models(args.pattern)
    if not names:
        print(f"no model matches {args.pattern!r}. Models: {', '.join(list_models())}")
        return 1
    print(f"{'name':<30} {'family':<18} {'params':>7}  {'observation':<16} weights")
    for name in names:
        m = get_model(name)
        print(f"{m.name:<30} {m.family:<18} {m.n_parameters() / 1e6:>6.2f}M  "
              f"{m.observation.describe():<16} {_weights(m.weights)}")
    return 0
