"""``crowdskill tune bottle``: every method's parameters for the bottle puzzle, chosen on
the tuning split with the same budget of validation episodes.

The split (``TUNING_RECORD``): ten tuning crowds as failing as the paper's (at least 42
of 50 demonstrations failed: the first ten such crowds from seed 100 on; 108 failed 39),
twenty validation starts each (ball beneath the tool) from the tuning stream of
``start_seed``: 200 episodes a candidate, where two crowds x ten starts (the split
before) could not tell 10 of 20 from 5 (p = 0.19). A test seed is refused
(:class:`~crowdskill.evaluation.TuningSplit`). Each method gets
``CANDIDATES_PER_METHOD`` candidates, each run on every validation start of every
tuning crowd, and every candidate is reported with its 95 % interval; a candidate
replaces the default only where the interval tells them apart
(:func:`crowdskill.evaluation.tuning.apart`; the default is the simpler):

- crowdskill: the cell size by the documented rule (a factor of the crowd's own data
  scale, :func:`crowdskill.cells.suggest_cell_sizes`; four factors with the default
  knobs; a tie goes to the larger, :func:`crowdskill.evaluation.tuning.coarser`), then
  four single changes at the best factor: the paper's inverse GP everywhere
  (``control`` "gp"), the paper's arrival-order cells with three partitions
  (``allocation`` "arrival"), both (the paper's configuration and the default before
  model-based control, ``PAPER``), a tenth of the LQR's control weight; each kept only
  if told apart from the best factor (which keeps the simpler: one controller, the
  order-free cells and the model the synthesis issue asks for);
- BC: width, weight decay and epochs; k-NN: k and feature scaling; goal-conditioned BC:
  width, weight decay and epochs; plain graph search: the route segments it replays and
  the cell size; Sobol cells: the number of cells and the cell size as a multiple of the
  centres' own spacing (a tie goes to the fewest cells, then the larger multiple).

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
from ..evaluation.tuning import apart
from ..mentors.bottle import beneath_start, crowd_demonstrations
from ..synthesis.controller import CONTROLS
from .bottle_methods import (FRAME, PAPER, PARAMS, build_library, make_baselines,
                             make_controller)

TUNING_RECORD = {"crowds": [100, 101, 102, 103, 104, 105, 106, 107, 109, 110],
                 "start_seed": 100, "starts_per_crowd": 20, "candidates_per_method": 8,
                 "min_demo_failures": 42}
CANDIDATES_PER_METHOD = TUNING_RECORD["candidates_per_method"]
# crowdskill's knobs before tuning (the cell-size candidates use them; each knob candidate
# changes one of them): fixed here, so that tuning does not depend on its own last output
DEFAULT_KNOBS = {"segment_points": 5, "lookahead": 5, "horizon": 12, "min_step": 0.01,
                 "stall_seconds": 1.0, "fallback_distance": 4.0, "partitions": 1,
                 "allocation": "cover", "control": "model", "rho": 1.0}
BASELINES_TUNED = ("bc", "knn", "gcbc", "graph_search", "sobol")


def register(sub):
    p = sub.add_parser("bottle", help="choose every method's bottle parameters on the "
                                      "tuning split (same budget for each)")
    p.add_argument("--crowd-seeds", type=int, nargs="+", default=TUNING_RECORD["crowds"])
    p.add_argument("--start-seed", type=int, default=TUNING_RECORD["start_seed"])
    p.add_argument("--starts", type=int, default=TUNING_RECORD["starts_per_crowd"],
                   help="validation starts per tuning crowd")
    p.add_argument("--methods", nargs="+", default=["crowdskill", *BASELINES_TUNED])
    p.add_argument("--control", choices=CONTROLS, default=None,
                   help="tune crowdskill with this control law only (default: 'model', "
                        "with 'gp', the paper's, among the candidates)")
    p.add_argument("--jobs", type=int, default=1,
                   help="processes the validation episodes run in (the same episodes)")
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/bottle-tuning.json"))
    p.add_argument("--resume", action="store_true",
                   help="keep the methods already in --json from this code and split (the "
                        "file is written after every method, so a run cut off part way "
                        "goes on where it stopped)")
    p.set_defaults(func=run)


def candidates(method, ours=None, control=None):
    """The candidate parameter sets of ``method`` (the current default first)."""
    if method == "bc":
        return [{"hidden": list(h), "alpha": a, "max_iter": m} for h, a, m in itertools.product(
            [(64, 64), (256, 256)], [1e-4, 1e-2], [200, 500])]
    if method == "knn":
        return [{"k": k, "scale": s} for s, k in itertools.product(["standard", "none"],
                                                                   [1, 5, 20, 50])]
    if method == "gcbc":
        return [{"hidden": list(h), "alpha": a, "max_iter": m} for h, a, m in itertools.product(
            [(256, 256), (64, 64)], [1e-4, 1e-2], [30, 10])]
    if method == "graph_search":
        return [{"horizon": h, "cell_size_factor": f} for f, h in itertools.product(
            [1.0, 2.0], [4, 1, 2, 12])]
    if method == "sobol":
        return [{"cells": n, "spacing": f} for f, n in itertools.product(
            [2.0, 1.0], [1 << 12, 1 << 13, 1 << 14, 1 << 15])]
    knobs = {**DEFAULT_KNOBS, **({"control": control} if control else {})}
    if method == "crowdskill-cells":
        return [{**knobs, "cell_size_factor": f} for f in CELL_SIZE_FACTORS]
    if method == "crowdskill-knobs":
        changes = [{"control": "gp"} if ours["control"] == "model" else {"control": "model"},
                   {"allocation": "arrival", "partitions": 3}, PAPER, {"rho": 0.1}]
        if control:  # one control law only: a shorter lookahead, half the fallback
            changes[0], changes[2] = {"lookahead": 3}, {"fallback_distance": 2.0}
        return [{**ours, **c} for c in changes]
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
    failures = [sum(d.outcome != "success" for d in c) for c in crowds]
    easy = [s for s, f in zip(split.crowd_seeds, failures)
            if f < TUNING_RECORD["min_demo_failures"]]
    if easy:
        print(f"WARNING tuning crowds {easy} failed fewer than "
              f"{TUNING_RECORD['min_demo_failures']} of 50 demonstrations: not as failing "
              "as the paper's")
    libs = {}

    def ours(p, ci):  # the knob candidates share their cell size's library
        key = (ci, p["cell_size_factor"], p["segment_points"], p["allocation"])
        if key not in libs:
            libs[key] = build_library(task.space, task.controls, crowds[ci], p)
        return make_controller(libs[key], task.goal, p, seed=split.crowd_seeds[ci])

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

    search = dict(split=split, sampler=beneath_start, tell_apart=True, jobs=args.jobs)
    chosen, record = dict(PARAMS), {}
    chosen["reference_data_scale"] = round(float(np.median(
        [data_scale(task.space, [d.states for d in c], DEFAULT_KNOBS["segment_points"])
         for c in crowds])), 5)
    crowd_info = [{"seed": s, "demo_failures": f} for s, f in zip(split.crowd_seeds, failures)]
    if args.resume:
        for name, (best, rec) in _kept(args.json, split, prov).items():
            chosen[name], record[name] = best, rec
            print(f"{name}: kept from {args.json}")

    def save():  # after every method: a run cut off part way keeps what it finished
        done = all(m in record for m in args.methods)
        write_result(args.json, {"split": split.to_dict(), "crowds": crowd_info,
                                 "chosen": chosen, "methods": record, "complete": done},
                     prov)

    if "crowdskill" in args.methods and "crowdskill" not in record:
        best, s1, n1 = grid_search(task, candidates("crowdskill-cells", control=args.control),
                                   ours, name="crowdskill cell size", prefer=coarser, **search)
        at = next(s for s in s1 if s["params"] == best)
        alt, s2, n2 = grid_search(task, candidates("crowdskill-knobs", best, args.control),
                                  ours, name="crowdskill knobs", **search)
        top = max(s2, key=lambda s: s["successes"])
        # a knob change must be told apart from the best cell size, and better
        if top["successes"] > at["successes"] and apart(top["successes"], top["episodes"],
                                                        at["successes"], at["episodes"]):
            best = top["params"]
        chosen["crowdskill"] = best
        record["crowdskill"] = {"scores": s1 + s2, "episodes": n1 + n2}
        save()
    for name in BASELINES_TUNED:
        if name in args.methods and name not in record:
            best, sc, n = grid_search(task, candidates(name), baseline(name), name=name,
                                      prefer=coarser, **search)
            chosen[name] = best
            record[name] = {"scores": sc, "episodes": n}
            save()
    save()
    print(f"wrote {args.json}")
    return 0


def _kept(path, split, prov):
    """``{method: (chosen, record)}`` of the tuning file at ``path`` that a resumed run
    keeps: all of them if the file was made on this split from this code (its commit's
    files it imported are this checkout's, clean), none otherwise."""
    import json
    if not Path(path).exists():
        return {}
    old = json.loads(Path(path).read_text())
    made = old.get("provenance", {})
    if (old.get("split") != split.to_dict() or made.get("dirty") is not False
            or not prov.same_code_as(made.get("commit"), made.get("code"))):
        print(f"{path}: another split or other code; nothing kept")
        return {}
    return {m: (old["chosen"][m], rec) for m, rec in old.get("methods", {}).items()}


def _shared_library(task, crowds, ci, p, cache):
    """The crowdskill library the baselines that share it (open loop, Sobol's GP
    hyperparameters, graph search's cells) are built on: crowdskill's chosen ``p``."""
    key = ("chosen", ci)
    if key not in cache:
        cache[key] = (build_library(task.space, task.controls, crowds[ci], p), p)
    return cache[key]
