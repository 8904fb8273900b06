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


# what a person typed wrong (a path, a name), as opposed to a fault of crowdskill's: one
# line on stderr and exit code 2, as argparse does for a bad option, not a traceback
USER_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
               PermissionError)


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from .library.store import LibraryLocked
    from .tasks import UnknownName
    try:
        return args.func(args) or 0
    except SystemExit as e:  # a job's own refusal, with its reason
        if not isinstance(e.code, str):
            raise
        return _refuse(e.code)
    except (*USER_ERRORS, LibraryLocked, UnknownName) as e:
        return _refuse(str(e) if e.args else repr(e))


def _refuse(message):
    print(f"crowdskill: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
