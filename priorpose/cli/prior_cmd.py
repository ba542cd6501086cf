"""``priorpose prior build|build-defaults|gaussian``: make category shape priors."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("prior", help="build category shape priors (mean shapes)")
    sub = p.add_subparsers(dest="prior_command", required=True)
    b = sub.add_parser("build", help="mean shape of a category's meshes -> prior .npz")
    b.add_argument("--meshes", nargs="+", required=True, help="mesh files and/or folders")
    b.add_argument("--category", required=True)
    b.add_argument("--points", type=int, default=1024, help="prior points")
    b.add_argument("--up", default="y", metavar="AXIS",
                   help="the meshes' up axis, one of +y (default), -y, +z, -z, +x, -x (becomes "
                        "the canonical +y); the same as for `priorpose synth --meshes`")
    b.add_argument("--iterations", type=int, default=300, help="Adam steps")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", required=True, help="output .npz")
    b.set_defaults(func=_build)
    d = sub.add_parser("build-defaults",
                       help="rebuild the shipped priors from the procedural generator")
    d.add_argument("--out", default=None, help="folder (default: the package's assets/priors)")
    d.add_argument("--instances", type=int, default=32)
    d.add_argument("--points", type=int, default=1024)
    d.add_argument("--iterations", type=int, default=200)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_build_defaults)
    g = sub.add_parser("gaussian", help="Gaussian (full covariance) ablation prior of a prior")
    g.add_argument("--prior", required=True, help="prior .npz")
    g.add_argument("--points", type=int, default=1024)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True)
    g.set_defaults(func=_gaussian)


def _build(args: argparse.Namespace) -> int:
    from priorpose.priors.builder import build_prior

    prior = build_prior(args.meshes, args.category, n_points=args.points, up=args.up,
                        iterations=args.iterations, seed=args.seed)
    prior.save(args.out)
    print(f"wrote {args.out}: {prior.provenance}")
    return 0


def _build_defaults(args: argparse.Namespace) -> int:
    from priorpose.priors.builder import build_default_priors

    priors = build_default_priors(args.out, n_instances=args.instances, n_points=args.points,
                                  iterations=args.iterations, seed=args.seed)
    for c, p in priors.items():
        print(f"{c}: {p.provenance}")
    return 0


def _gaussian(args: argparse.Namespace) -> int:
    from priorpose.core.prior import CategoryPrior
    from priorpose.priors.builder import gaussian_prior

    g = gaussian_prior(CategoryPrior.load(args.prior), args.points, args.seed)
    g.save(args.out)
    print(f"wrote {args.out}: {g.provenance}")
    return 0
