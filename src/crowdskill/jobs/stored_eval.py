"""``crowdskill eval bottle --library NAME [--store URL]``: the controller of a library
the crowd built (through the service, a file or a PostgreSQL server) on fresh starts of
each family, in place of simulated crowds. The library is only read (replayed in memory
from its log), so a server or builder may go on writing it."""
from __future__ import annotations

from .. import progress
from ..envs.bottle import BottleTask
from ..evaluation import Provenance, evaluate, ledger, starts_for, write_result
from ..evaluation.seeds import role_of

# a stored library's default starts: a tuning seed's (a user's look at their library
# is not a held-out result; --start-seed 10000... for one, recorded in the test ledger)
LIBRARY_START_SEED = 0


def open_read_only(location):
    """The library at ``location`` replayed in memory from its log (every logged
    demonstration, in the log's order; what its builder does), the store opened for
    reading only: no lock is taken, nothing is migrated or written, so a server or
    builder may go on writing it. (A published snapshot would not do: the bottle's
    controller rebuilds the library in other orders, which needs the raw log.)"""
    from ..library.builder import replay
    from ..library.store import redact, store_exists
    if not store_exists(location):
        raise SystemExit(f"{redact(location)}: no crowdskill library here")
    return replay(location)[0]


def run_stored(args, families, params):
    """Evaluate the stored library ``args.library`` (with ``args.store``) on
    ``args.starts`` (default 50) starts of every family of ``families`` ({name:
    sampler}) from the evaluation stream of ``args.start_seed`` (default
    ``LIBRARY_START_SEED``, a tuning seed)."""
    from ..library.store_postgres import location
    where = location(args.store, args.library) if args.store else args.library
    lib = open_read_only(where)
    try:
        return _evaluate(lib, where, args, families, params)
    finally:
        lib.close()


def _evaluate(lib, where, args, families, params):
    from ..library.store import redact
    from .bottle_methods import FRAME, make_controller
    task = BottleTask(FRAME)
    if lib.space.to_dict() != task.space.to_dict():
        raise SystemExit(f"{redact(where)}: not a bottle library (its states are "
                         f"{lib.space.names})")
    seed = LIBRARY_START_SEED if args.start_seed is None else args.start_seed
    n = args.starts or 50
    prov = Provenance(seeds={"evaluation_starts": seed, "role": role_of(seed, "undocumented"),
                             "streams": "numpy default_rng([role tag, seed, family]); tag "
                                        "evaluation=2"})
    p = {**params["crowdskill"], "cell_size": lib.cell_size}
    ctrl = make_controller(lib, task.goal, p, seed=seed)
    stats = lib.stats()
    print(f"{redact(where)}: {stats['demonstrations']} demonstrations, {lib.n_cells} cells, "
          f"cell size {lib.cell_size:.4g}")
    env = task.make_env()
    report = {"library": redact(where), "demonstrations": stats["demonstrations"],
              "cells": lib.n_cells, "cell_size": lib.cell_size, "start_families": []}
    for k, (name, f) in enumerate(families.items()):
        starts = starts_for("evaluation", seed, n, f, k)
        with progress.bar(total=n, desc=f"crowdskill, {name}", unit="ep") as bar:
            r = evaluate(task, {"crowdskill": ctrl}, starts, bar=bar, env=env)["crowdskill"]
        report["start_families"].append({"name": name, "starts": n, "successes": r.successes,
                                         "solved": r.solved, "modes": r.modes,
                                         "fallback_reasons": r.fallback_reasons,
                                         "terminal_reasons": r.terminal_reasons})
        print(f"  {name} starts: {r.successes}/{n}, modes {r.modes}")
    first = report["start_families"][0]
    report.update(starts=n, successes=first["successes"], modes=first["modes"])
    ledger.record(args.json, "bottle:library", seed,
                  {f["name"]: f["successes"] for f in report["start_families"]}, prov)
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    return 0
