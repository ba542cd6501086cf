"""The ``priorpose`` command line.

Each subcommand lives in a module of this package named ``*_cmd`` that defines
``register(subparsers)``; the subcommand sets ``func`` (called with the parsed args).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from priorpose.errors import PriorPoseError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="priorpose", description="Category-level object pose estimation (PriorPose)."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name.endswith("_cmd")):
        importlib.import_module(f"{__name__}.{mod}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from priorpose import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print(f"priorpose {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a clear line for users; the traceback with --debug
        if args.debug:
            raise
        if isinstance(e, PriorPoseError):
            print(f"priorpose {args.command}: error: {e}", file=sys.stderr)
            return 1
        where = f" ({e.filename})" if isinstance(e, OSError) and e.filename else ""
        print(f"priorpose {args.command}: error: {type(e).__name__}{where}: {e}\n"
              "(an unexpected error: run again with --debug for the traceback, and please "
              "report it)", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
