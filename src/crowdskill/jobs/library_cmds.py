"""``crowdskill library ...``: stats, plot and rebuild of a library: a file, or, with
``--store postgresql://...``, a library of that name on the server."""
from __future__ import annotations

import json

from .. import progress


def register(sub):
    s = sub.add_parser("stats", help="print a library's statistics (a table; --json: JSON)")
    s.add_argument("path", help="a library file, or a library name with --store")
    s.add_argument("--json", action="store_true", help="JSON instead of the table")
    _store_arg(s)
    s.set_defaults(func=_stats)
    p = sub.add_parser("plot", help="cells and edges projected onto two dimensions (PNG)")
    p.add_argument("path")
    p.add_argument("--dims", nargs=2, default=None, help="two state dimension names")
    p.add_argument("--out", default=None, help="PNG path (default: next to the library)")
    _store_arg(p)
    p.set_defaults(func=_plot)
    r = sub.add_parser("rebuild", help="rebuild a library from its raw demonstration log "
                                       "with other parameters")
    r.add_argument("path", help="the library to read")
    r.add_argument("out", help="the new library file")
    r.add_argument("--cell-size", type=float)
    r.add_argument("--segment-points", type=int)
    r.add_argument("--max-segments-per-edge", type=int)
    r.add_argument("--max-segments-per-cell", type=int)
    r.add_argument("--allocation", choices=("arrival", "cover"),
                   help="cells in the demonstrations' order (the paper's) or a cover of them "
                        "all (the same library for any order)")
    _store_arg(r)
    r.set_defaults(func=_rebuild)


def _store_arg(p):
    p.add_argument("--store", default=None, metavar="postgresql://...",
                   help="the library (and a rebuild's output) on this PostgreSQL server")


def _where(args, name):
    if args.store is None:
        return name
    from ..library.store_postgres import location
    return location(args.store, name)


def _open(args):
    from ..library import KnowledgeLibrary
    return KnowledgeLibrary.open(_where(args, args.path))


def _stats(args):
    from ..tables import table
    lib = _open(args)
    st = lib.stats()
    if args.json:
        print(json.dumps(st, indent=1))
        return
    index = st.pop("index", {})
    print(table([[k, v] for k, v in st.items()] + [[f"index {k}", v] for k, v in index.items()
                                                   if not isinstance(v, (dict, list))],
                ["", args.path]))
    print(f"allocation {lib.allocation}; states {', '.join(lib.space.names)}; controls "
          f"{', '.join(lib.controls.names)}")


def _plot(args):
    from ..plots import plot_library
    lib = _open(args)
    dims = args.dims or lib.space.names[:2]
    out = args.out or args.path + ".png"
    plot_library(lib, out, dims=dims)
    print(f"wrote {out}")


def _rebuild(args):
    lib = _open(args)
    changes = {k: v for k, v in (("cell_size", args.cell_size),
                                 ("segment_points", args.segment_points),
                                 ("max_segments_per_edge", args.max_segments_per_edge),
                                 ("max_segments_per_cell", args.max_segments_per_cell),
                                 ("allocation", args.allocation))
               if v is not None}
    n = lib.stats()["demonstrations"]
    with progress.bar(total=n, desc="rebuilding", unit="demo") as bar:
        new = lib.rebuild(path=_where(args, args.out), progress=bar.update, **changes)
    print(f"rebuilt {n} demonstrations into {args.out} with {changes}:")
    print(json.dumps({k: v for k, v in new.stats().items() if k != "index"}, indent=1))
    new.close()
