"""``crowdskill bench rollouts``: the bottle evaluation's episodes serially, then on Ray
with 1 and with 2 workers, wall time from the first call (Ray's start, the workers'
start-up and numba compilation included), and whether every run's episodes are the
serial run's. Run it alone: parallel jobs on a 2-core machine distort the ratios."""
from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np

from ..evaluation import Provenance, evaluate, starts_for, write_result
from ..evaluation.parallel import RayEpisodes


def register(sub):
    p = sub.add_parser("rollouts", help="bottle episodes serially and on Ray workers (1, 2): "
                                        "wall time and identical results")
    p.add_argument("--crowd", type=int, default=100, help="a tuning crowd")
    p.add_argument("--starts", type=int, default=16)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=run)


def _hash(eps):
    h = hashlib.sha1()
    for e in eps:
        h.update(np.ascontiguousarray(e.controls, np.float64).tobytes())
    return h.hexdigest()[:16]


def run(args):
    from ..envs.bottle import BottleTask
    from ..jobs import bottle_methods as bm
    from ..mentors.bottle import beneath_start
    prov = Provenance(seeds={"crowd": args.crowd, "starts": f"tuning stream of {args.crowd}"})
    task = BottleTask(bm.FRAME)
    env = task.make_env()
    _, ctrl = bm.crowd_controller(task, env, args.crowd)
    pols = {"crowdskill": ctrl}
    starts = starts_for("tuning", args.crowd, args.starts, beneath_start, 11)
    t0 = time.perf_counter()
    res, eps = evaluate(task, pols, starts, seed=0, env=env, keep=True)
    rows = [{"runner": "serial", "workers": 1, "wall_s": time.perf_counter() - t0,
             "successes": res["crowdskill"].successes, "hash": _hash(eps["crowdskill"])}]
    print(f"serial: {rows[0]['wall_s']:.1f} s, {rows[0]['successes']}/{len(starts)}")
    for n in args.workers:
        runner = RayEpisodes(workers=n)
        t0 = time.perf_counter()
        res, eps = runner.evaluate(task, pols, starts, seed=0, keep=True)
        rows.append({"runner": "ray", "workers": n, "wall_s": time.perf_counter() - t0,
                     "successes": res["crowdskill"].successes, "hash": _hash(eps["crowdskill"])})
        runner.close()
        print(f"ray, {n} workers: {rows[-1]['wall_s']:.1f} s, {rows[-1]['successes']}"
              f"/{len(starts)}, same episodes as serial: {rows[-1]['hash'] == rows[0]['hash']}")
    by = {r["workers"]: r["wall_s"] for r in rows if r["runner"] == "ray"}
    out = {"episodes": len(starts), "runs": rows,
           "identical": all(r["hash"] == rows[0]["hash"] for r in rows),
           "speedup_2_over_1": by[1] / by[2] if 1 in by and 2 in by else None}
    print(f"speed-up, 2 workers over 1: {out['speedup_2_over_1']}")
    if args.json:
        write_result(args.json, out, prov)
    return 0
