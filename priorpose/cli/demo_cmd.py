"""``priorpose demo``: the end-to-end demo on an embedded synthetic scene."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="render a seeded scene, estimate poses, print errors")
    p.add_argument("--out", default="outputs/demo", help="folder for the pictures")
    p.add_argument("--seed", type=int, default=15,
                   help="scene seed (SynthNOCS test split; 15 has five categories)")
    p.add_argument("--config", default=None, help="config file or preset (default: 'default')")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from priorpose.demo import format_table, run_demo

    res = run_demo(args.out, args.seed, args.config)
    print(f"priorpose demo: scene seed {args.seed} (test split), backend "
          f"{res.config['backend']['name']!r}")
    print(format_table(res.rows))
    print("timings: " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in res.seconds.items()))
    print("rotation error: geodesic; y-axis angle for bottle/bowl/can and handle-hidden mugs")
    for f in res.files:
        print(f"wrote {f}")
    return 0
