"""``crowdskill serve`` and ``crowdskill mentor add``."""
from __future__ import annotations

from pathlib import Path


def register(sub):
    s = sub.add_parser("serve", help="run the HTTP API (uvicorn)")
    s.add_argument("--data", default="crowdskill-data/service", help="libraries and tokens")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8080)
    s.add_argument("--rate-per-minute", type=int, default=600, help="requests per token")
    s.add_argument("--library", action="append", default=[],
                   choices=["block", "bottle"], help="create a built-in library if missing")
    s.set_defaults(func=_serve)
    m = sub.add_parser("mentor", help="manage mentors")
    ms = m.add_subparsers(dest="mentor_command", metavar="COMMAND")
    m.set_defaults(func=lambda a: m.print_help())
    a = ms.add_parser("add", help="create a mentor and print its API token (shown once)")
    a.add_argument("name")
    a.add_argument("--admin", action="store_true", help="may create libraries")
    a.add_argument("--data", default="crowdskill-data/service")
    a.set_defaults(func=_add)


def builtin_library(root, name):
    """Create the block or bottle library under ``root`` if it does not exist."""
    from ..library import KnowledgeLibrary
    p = Path(root) / "libraries" / f"{name}.sqlite"
    if p.exists():
        return p
    p.parent.mkdir(parents=True, exist_ok=True)
    if name == "block":
        from ..envs.block import BlockEnv
        env = BlockEnv()
        lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                               segment_points=5, path=p)
    else:
        from ..envs.bottle import control_space, state_space
        from ..jobs.bottle_methods import FRAME, empty_library_params
        lib = KnowledgeLibrary(state_space(FRAME), control_space(), path=p,
                               **empty_library_params())
    lib.close()
    return p


def _serve(args):
    import uvicorn
    from .app import create_app
    for name in args.library:
        builtin_library(args.data, name)
    uvicorn.run(create_app(args.data, rate_per_minute=args.rate_per_minute), host=args.host,
                port=args.port, log_level="warning")


def _add(args):
    from .auth import Tokens
    Path(args.data).mkdir(parents=True, exist_ok=True)
    print(Tokens(Path(args.data) / "auth.sqlite").add(args.name, admin=args.admin))
