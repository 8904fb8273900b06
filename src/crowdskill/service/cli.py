"""``crowdskill serve``, ``crowdskill build`` and ``crowdskill mentor add|revoke``."""
from __future__ import annotations

from pathlib import Path

from .. import tasks
from .decode import DECODE_BUDGET

WS_MAX_BYTES = 65_536   # the largest WebSocket message `serve` takes


def register(sub):
    s = sub.add_parser("serve", help="run the HTTP API (uvicorn)")
    s.add_argument("--data", default="crowdskill-data/service", help="libraries and tokens")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8080)
    s.add_argument("--teleop-port", type=int, default=None,
                   help="the teleoperation page's sockets in a process of their own on this "
                        "port (default: --port + 1), so that uploads never hold up its "
                        "frames; 0: served by the API's process at --port")
    s.add_argument("--rate-per-minute", type=int, default=600, help="requests per token")
    s.add_argument("--decode-budget-mib", type=float, default=DECODE_BUDGET / 2 ** 20,
                   help="memory a Parquet upload's decode may take, in its own process")
    s.add_argument("--library", action="append", default=[],
                   choices=tasks.names(with_library_defaults=True),
                   help="create a built-in task's library if missing")
    s.add_argument("--store", default=None, metavar="postgresql://...",
                   help="libraries and tokens on this PostgreSQL server (default: SQLite "
                        "files under --data)")
    s.set_defaults(func=_serve)
    b = sub.add_parser("build", help="the one builder of a library: applies the log that "
                                     "`serve --store` processes append to, publishes snapshots")
    b.add_argument("--library", required=True,
                   help="the library's name with --store, else its file")
    b.add_argument("--store", default=None, metavar="postgresql://...")
    b.add_argument("--publish-seconds", type=float, default=1.0,
                   help="while uploads keep arriving, a snapshot at least this often")
    b.add_argument("--once", action="store_true",
                   help="stop when nothing is pending (default: run until killed)")
    b.set_defaults(func=_build)
    m = sub.add_parser("mentor", help="manage mentors")
    ms = m.add_subparsers(dest="mentor_command", metavar="COMMAND")
    m.set_defaults(func=lambda a: m.print_help())
    a = ms.add_parser("add", help="create a mentor and print its API token (shown once)")
    a.add_argument("name")
    a.add_argument("--admin", action="store_true", help="may create libraries")
    a.add_argument("--data", default="crowdskill-data/service")
    a.add_argument("--store", default=None, metavar="postgresql://...",
                   help="the PostgreSQL server that `serve --store` uses")
    a.set_defaults(func=_add)
    r = ms.add_parser("revoke", help="withdraw every API token of a mentor (their uploads stay)")
    r.add_argument("name")
    r.add_argument("--data", default="crowdskill-data/service")
    r.add_argument("--store", default=None, metavar="postgresql://...")
    r.set_defaults(func=_revoke)


def builtin_library(root, name, store=None, library=None):
    """Create the library of the registered task ``name`` (its spaces and library
    defaults, :mod:`crowdskill.tasks`) under ``root`` (or on ``store``) if it does not
    exist, named ``library`` (default: the task's name)."""
    from ..library import KnowledgeLibrary
    from ..library.store import store_exists
    from .libraries import library_location
    p = library_location(root, library or name, store)
    if store_exists(p):
        return p
    task = tasks.get(name)
    if task.library_defaults is None:
        raise ValueError(f"task {name!r} has no library defaults: its cell size comes "
                         "from its data (crowdskill eval gym)")
    Path(root, "libraries").mkdir(parents=True, exist_ok=True)
    states, controls = task.spaces()
    KnowledgeLibrary(states, controls, path=p, **task.library_defaults()).close()
    return p


def _serve(args):
    import threading

    import uvicorn
    from .app import create_app
    from .teleop_app import start_teleop
    for name in args.library:
        builtin_library(args.data, name, args.store)
    teleop_port = args.port + 1 if args.teleop_port is None else args.teleop_port
    child = (start_teleop(args.host, args.port, teleop_port, WS_MAX_BYTES)
             if teleop_port else None)
    # a teleoperation message is a command of a few numbers: uvicorn's 16 MiB default
    # would let one message hold a session's worth of memory
    app = create_app(args.data, rate_per_minute=args.rate_per_minute, store=args.store,
                     decode_budget=int(args.decode_budget_mib * 2 ** 20),
                     teleop_port=teleop_port or None)

    class Api(uvicorn.Server):
        """At a stop the teleoperation process stops first: its sessions end, and their
        episodes are uploaded to this API, which must still be listening then."""

        def handle_exit(self, sig, frame):
            if child is None or not child.is_alive() or getattr(self, "_stopping", False):
                return super().handle_exit(sig, frame)
            self._stopping = True

            def stop():
                child.terminate()
                child.join(60)
                super(Api, self).handle_exit(sig, frame)
            threading.Thread(target=stop, daemon=True).start()

    try:
        Api(uvicorn.Config(app, host=args.host, port=args.port, log_level="warning",
                           ws_max_size=WS_MAX_BYTES)).run()
    finally:
        if child is not None and child.is_alive():
            child.terminate()
            child.join(10)


def _build(args):
    from ..library.builder import LibraryBuilder
    from ..library.store import redact
    where = args.library
    if args.store is not None:
        from ..library.store_postgres import location
        where = location(args.store, args.library)
    print(f"building {redact(where)} (waiting for its writer lock if another builder has "
          "it)", flush=True)
    b = LibraryBuilder(where, publish_seconds=args.publish_seconds)
    b.run(once=args.once, log=lambda m: print(m, flush=True))
    print(f"applied {b.applied} log entries", flush=True)


def _revoke(args):
    from .auth import Tokens
    n = Tokens(args.store or Path(args.data) / "auth.sqlite").revoke(args.name)
    if not n:
        raise SystemExit(f"mentor revoke: {args.name!r} has no token")
    print(f"revoked {n} token(s) of {args.name!r}")


def _add(args):
    from .auth import Tokens
    Path(args.data).mkdir(parents=True, exist_ok=True)
    print(Tokens(args.store or Path(args.data) / "auth.sqlite").add(args.name, admin=args.admin))
