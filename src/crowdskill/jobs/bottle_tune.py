"""``crowdskill tune bottle``: every method's parameters for the bottle puzzle, chosen on
the tuning split with the same budget of validation episodes.

The split: crowds ``TUNING_RECORD["crowds"]`` and validation starts (ball beneath the
tool) from the tuning stream of ``start_seed``; a test seed is refused
(:class:`~crowdskill.evaluation.TuningSplit`). Each method gets
``CANDIDATES_PER_METHOD`` candidates, each run on every validation start of every
tuning crowd:

- crowdskill: the cell size by the documented rule (a factor of the crowd's own data
  scale, :func:`crowdskill.cells.suggest_cell_sizes`; four factors with the default
  knobs; a tie goes to the larger, :func:`crowdskill.evaluation.tuning.coarser`), then
  four single changes of the controller's knobs at the best factor (kept only if
  strictly better than every factor);
- BC: width, weight decay and epochs; k-NN: k and feature scaling; Sobol cells: the
  number of cells and the cell size as a multiple of the centres' own spacing (a tie
  goes to the fewest cells, then the larger multiple, as for crowdskill).

The chosen parameters are written to the JSON; ``bottle_methods.PARAMS`` holds them
(a test checks that the two agree).
"""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from .. import progress
from ..cells import CELL_SIZE_FACTORS, data_scale
from ..envs.bottle import BottleTask
from ..evaluation import Provenance, TuningSplit, coarser, grid_search, write_result
from ..mentors.bottle import beneath_start, crowd_demonstrations
from .bottle_methods import (FRAME, PARAMS, build_library, make_baselines,
                             make_controller)

TUNING_RECORD = {"crowds": [100, 101], "start_seed": 100, "starts_per_crowd": 10,
                 "candidates_per_method": 8}
CANDIDATES_PER_METHOD = TUNING_RECORD["candidates_per_method"]
# crowdskill's knobs before tuning (the cell-size candidates use them; each knob candidate
# changes one of them): fixed here, so that tuning does not depend on its own last output
DEFAULT_KNOBS = {"segment_points": 5, "lookahead": 5, "horizon": 12, "min_step": 0.01,
                 "stall_seconds": 1.0, "fallback_distance": 4.0, "partitions": 3}


def register(sub):
    p = sub.add_parser("bottle", help="choose every method's bottle parameters on the "
                                      "tuning split (same budget for each)")
    p.add_argument("--crowd-seeds", type=int, nargs="+", default=TUNING_RECORD["crowds"])
    p.add_argument("--start-seed", type=int, default=TUNING_RECORD["start_seed"])
    p.add_argument("--starts", type=int, default=TUNING_RECORD["starts_per_crowd"],
                   help="validation starts per tuning crowd")
    p.add_argument("--methods", nargs="+", default=["crowdskill", "bc", "knn", "sobol"])
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/bottle-tuning.json"))
    p.set_defaults(func=run)


def candidates(method, ours=None):
    """The candidate parameter sets of ``method`` (the current default first)."""
    if method == "bc":
        return [{"hidden": list(h), "alpha": a, "max_iter": m} for h, a, m in itertools.product(
            [(64, 64), (256, 256)], [1e-4, 1e-2], [200, 1000])]
    if method == "knn":
        return [{"k": k, "scale": s} for s, k in itertools.product(["standard", "none"],
                                                                   [1, 5, 20, 50])]
    if method == "sobol":
        return [{"cells": n, "spacing": f} for f, n in itertools.product(
            [1.0, 2.0], [1 << 12, 1 << 13, 1 << 14, 1 << 15])]
    if method == "crowdskill-cells":
        return [{**DEFAULT_KNOBS, "cell_size_factor": f} for f in CELL_SIZE_FACTORS]
    if method == "crowdskill-knobs":
        return [{**ours, **c} for c in ({"lookahead": 3}, {"min_step": 0.0},
                                        {"stall_seconds": None}, {"fallback_distance": 2.0})]
    raise ValueError(f"unknown method {method!r}")


def run(args):
    split = TuningSplit(args.crowd_seeds, args.start_seed, args.starts)
    prov = Provenance(seeds={"tuning": split.to_dict()})
    task = BottleTask(FRAME)
    env = task.make_env()
    crowds = []
    for s in split.crowd_seeds:
        with progress.bar(total=50, desc=f"tuning crowd {s}", unit="demo") as bar:
            crowds.append(crowd_demonstrations(env, 50, seed=s, progress=bar.update))
    libs = {}

    def ours(p, ci):  # the knob candidates share their cell size's library
        key = (ci, p["cell_size_factor"], p["segment_points"])
        if key not in libs:
            libs[key] = build_library(task.space, task.controls, crowds[ci], p)
        lib = libs[key]
        return make_controller(lib, task.goal, p, seed=split.crowd_seeds[ci])

    def baseline(name):
        def build(p, ci):
            lib, lp = _shared_library(task, crowds, ci, chosen["crowdskill"], libs)
            # a single controller: the baselines that share crowdskill's GP
            # hyperparameters (open loop, Sobol cells) need only those
            ctrl = make_controller(lib, task.goal, {**lp, "partitions": 1},
                                   seed=split.crowd_seeds[ci])
            params = {**PARAMS, "crowdskill": lp, name: p}
            return make_baselines(task.space, task.controls, crowds[ci], lib, task.goal, ctrl,
                                  params, seed=split.crowd_seeds[ci], which=(name,))[name]
        return build

    chosen, record = dict(PARAMS), {}
    chosen["reference_data_scale"] = round(float(np.median(
        [data_scale(task.space, [d.states for d in c], DEFAULT_KNOBS["segment_points"])
         for c in crowds])), 5)
    if "crowdskill" in args.methods:
        best, s1, n1 = grid_search(task, candidates("crowdskill-cells"), ours, split,
                                   beneath_start, name="crowdskill cell size", prefer=coarser)
        top = max(s["successes"] for s in s1)
        alt, s2, n2 = grid_search(task, candidates("crowdskill-knobs", best), ours, split,
                                  beneath_start, name="crowdskill knobs")
        if max(s["successes"] for s in s2) > top:  # a tie keeps the default knobs
            best = alt
        chosen["crowdskill"] = best
        record["crowdskill"] = {"scores": s1 + s2, "episodes": n1 + n2}
    for name in ("bc", "knn", "sobol"):
        if name in args.methods:
            best, sc, n = grid_search(task, candidates(name), baseline(name), split,
                                      beneath_start, name=name, prefer=coarser)
            chosen[name] = best
            record[name] = {"scores": sc, "episodes": n}
    crowd_info = [{"seed": s, "demo_failures": sum(d.outcome != "success" for d in c)}
                  for s, c in zip(split.crowd_seeds, crowds)]
    write_result(args.json, {"split": split.to_dict(), "crowds": crowd_info, "chosen": chosen,
                             "methods": record}, prov)
    print(f"wrote {args.json}")
    return 0


def _shared_library(task, crowds, ci, p, cache):
    """The crowdskill library the baselines that share it (open loop, Sobol's GP
    hyperparameters) are built on: crowdskill's chosen parameters ``p``."""
    key = ("chosen", ci)
    if key not in cache:
        cache[key] = (build_library(task.space, task.controls, crowds[ci], p), p)
    return cache[key]
