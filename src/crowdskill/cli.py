"""The ``crowdskill`` command line."""
from __future__ import annotations

import argparse
import sys

from . import __version__


def build_parser():
    p = argparse.ArgumentParser(prog="crowdskill",
                                description="Robots learning physical skills from a crowd.")
    p.add_argument("--version", action="version", version=f"crowdskill {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    from .commands import register_all
    register_all(sub)
    return p


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return args.func(args) or 0


if __name__ == "__main__":
    sys.exit(main())
