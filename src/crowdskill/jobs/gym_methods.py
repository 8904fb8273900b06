"""The methods of ``crowdskill eval gym`` and how their parameters are chosen
(``docs/gym-protocol.md``): nothing is looked up by the environment's id.

crowdskill's cell size is a factor of the crowd's data scale (the documented rule,
:func:`crowdskill.cells.suggest_cell_sizes`); that factor, the controller's knobs and
each baseline's hyperparameters are chosen by :func:`crowdskill.evaluation.grid_search`
on a :class:`~crowdskill.evaluation.TuningSplit`, with the same number of candidates
(and so of validation episodes) for every method. Every method leaves out the task's
``ignore`` dimensions.
"""
from __future__ import annotations

import warnings

import numpy as np

from .. import progress
from ..baselines import BehaviourCloning, KNNRegression, NearestReplay, OpenLoopRoute
from ..cells import CELL_SIZE_FACTORS, data_scale
from ..evaluation import coarser, grid_search
from ..library import KnowledgeLibrary
from ..synthesis import SkillController
from .discretization import sobol_cells, sobol_spacing

# the defaults: each method's first candidate (a tie among candidates with the same
# library goes to it, and is reported; among cell sizes, to the coarsest)
DEFAULTS = {
    "crowdskill": {"cell_size_factor": 1.0, "segment_points": 5, "lookahead": 3, "horizon": 4,
                   "min_step": 0.0, "stall_seconds": None, "fallback_distance": 2.0,
                   "hold_pull": 1.0, "control": "model", "rho": 1.0, "allocation": "cover"},
    "bc": {"hidden": [64, 64], "alpha": 1e-3, "max_iter": 400},
    "knn": {"k": 5, "scale": "standard"},
    "sobol": {"cells": 1 << 10, "spacing": 1.0},
}
CANDIDATES_PER_METHOD = 8
TUNED = ("crowdskill", "bc", "knn", "sobol")
ALL = ("crowdskill", "crowdskill_gp", "bc", "bc_success_only", "knn", "replay", "open_loop",
       "sobol")


def candidates(method, ours=None, n=CANDIDATES_PER_METHOD, control=None):
    """The first ``n`` candidate parameter sets of ``method`` (the default first).
    crowdskill is chosen in two stages: "crowdskill-cells" (the cell-size factors of the
    rule), then "crowdskill-knobs" (single changes of the knobs at the best factor),
    together as many candidates as each baseline has."""
    D = DEFAULTS
    ours_default = {**D["crowdskill"], **({"control": control} if control else {})}
    if method == "crowdskill-cells":
        out = [{**ours_default, "cell_size_factor": round(f, 4)} for f in CELL_SIZE_FACTORS]
        return out[:max(1, n // 2)]
    if method == "crowdskill-knobs":
        base = ours or ours_default
        # the other control law is a candidate unless one was asked for
        first = ({"stall_seconds": 1.0} if control else
                 {"control": "gp" if base["control"] == "model" else "model"})
        out = [{**base, **c} for c in (first, {"lookahead": 5}, {"fallback_distance": 4.0},
                                       {"rho": 0.1})]
        return out[:n - max(1, n // 2)]
    if method == "bc":
        out = [D["bc"]] + [{"hidden": list(h), "alpha": a, "max_iter": m} for h, a, m in (
            ((256, 256), 1e-3, 400), ((64, 64), 1e-4, 400), ((64, 64), 1e-2, 400),
            ((64, 64), 1e-3, 1000), ((64, 64), 1e-3, 200), ((256, 256), 1e-4, 1000),
            ((256, 256), 1e-2, 1000))]
    elif method == "knn":
        out = [D["knn"]] + [{"k": k, "scale": s} for s, k in (
            ("standard", 1), ("standard", 10), ("standard", 20), ("none", 1), ("none", 5),
            ("none", 10), ("none", 20))]
    elif method == "sobol":
        out = [D["sobol"]] + [{"cells": c, "spacing": f} for c, f in (
            (1 << 8, 1.0), (1 << 12, 1.0), (1 << 14, 1.0), (1 << 8, 2.0), (1 << 10, 2.0),
            (1 << 12, 2.0), (1 << 14, 2.0))]
    else:
        raise ValueError(f"unknown method {method!r}")
    return out[:n]


class Notes(list):
    """The warnings the methods raise while they are built (e.g. "no demonstration
    reaches the goal region"), each kept once with where it came from."""

    def add(self, where, message):
        text = f"{where}: {message}"
        if text not in self:
            self.append(text)
            print(f"WARNING {text}")


def cell_size(space, demos, p):
    """``cell_size_factor`` times the demonstrations' data scale (the documented rule);
    an explicit ``cell_size`` wins."""
    if p.get("cell_size") is not None:
        return float(p["cell_size"])
    return p["cell_size_factor"] * data_scale(space, [d.states for d in demos],
                                              p["segment_points"])


def build_library(desc, demos, p, preallocated=None, t=None):
    task = desc.task
    lib = KnowledgeLibrary(task.space, task.controls,
                           cell_size=t if t is not None else cell_size(task.space, demos, p),
                           segment_points=p["segment_points"], preallocated=preallocated,
                           allocation=p.get("allocation", "cover"))
    lib.add_many(demos)
    return lib


def make_controller(desc, lib, p, notes=None, where="crowdskill", replan_period=0.0,
                    hyper=None, seed=0):
    """crowdskill's controller with the knobs ``p``; its warnings go to ``notes``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = SkillController(lib, desc.task.goal, replan_period=replan_period, hyper=hyper,
                            lookahead=p["lookahead"], horizon=p["horizon"],
                            relative=desc.ignore, min_step=p["min_step"],
                            stall_seconds=p["stall_seconds"],
                            fallback_distance=p.get("fallback_distance", 2.0),
                            hold_pull=p.get("hold_pull", 1.0), control=p.get("control", "gp"),
                            rho=p.get("rho", 1.0), seed=seed)
    for w in caught:
        if notes is not None:
            notes.add(where, str(w.message))
        else:
            warnings.warn(w.message, stacklevel=2)
    return c


def sobol_library(desc, demos, ours, sobol, seed=0):
    """The earlier method's library: ``sobol["cells"]`` Sobol centres over the box (the
    ignored dimensions at their range's centre), cell size ``sobol["spacing"]`` times
    the centres' median nearest-neighbour spacing."""
    sp = desc.task.space
    centres = sobol_cells(sp, int(sobol["cells"]), seed, fixed=desc.ignore)
    t = float(sobol["spacing"]) * sobol_spacing(sp, centres, ignore=desc.ignore)
    return build_library(desc, demos, ours, preallocated=centres, t=t)


def make_methods(desc, demos, params, seed=0, which=ALL, notes=None, tag=""):
    """``{name: policy}`` fitted on ``demos`` with ``params`` (a dict per method), and
    crowdskill's library (or None)."""
    task, out, lib, ours = desc.task, {}, None, None
    p = params["crowdskill"]
    if any(w in which for w in ("crowdskill", "crowdskill_gp", "open_loop", "sobol")):
        lib = build_library(desc, demos, p)
        ours = make_controller(desc, lib, p, notes, f"crowdskill{tag}", seed=seed)
    succ = [d for d in demos if d.outcome == "success"]
    for name in which:
        if name == "crowdskill":
            out[name] = ours
        elif name == "crowdskill_gp":  # the paper's controller: the inverse GP everywhere
            out[name] = make_controller(desc, lib, {**p, "control": "gp"}, notes,
                                        f"crowdskill_gp{tag}", hyper=ours.hyper, seed=seed)
        elif name == "bc" or (name == "bc_success_only" and succ):
            out[name] = BehaviourCloning(task.space, task.controls, ignore=desc.ignore,
                                         seed=seed, **_bc(params["bc"])).fit(
                demos if name == "bc" else succ)
        elif name == "bc_success_only":
            if notes is not None:
                notes.add(f"bc_success_only{tag}", "no demonstration succeeded: not run")
        elif name == "knn":
            out[name] = KNNRegression(task.space, task.controls, ignore=desc.ignore,
                                      **params["knn"]).fit(demos)
        elif name == "replay":
            out[name] = NearestReplay(task.space, task.controls, demos, ignore=desc.ignore)
        elif name == "open_loop":
            out[name] = OpenLoopRoute(make_controller(desc, lib, p, notes, f"open loop{tag}",
                                                      replan_period=np.inf, hyper=ours.hyper))
        elif name == "sobol":
            slib = sobol_library(desc, demos, p, params["sobol"], seed)
            out[name] = make_controller(desc, slib, p, notes, f"sobol{tag}", hyper=ours.hyper,
                                        seed=seed)
    return out, lib


def _bc(p):
    return {"hidden": tuple(p["hidden"]), "alpha": p["alpha"], "max_iter": p["max_iter"]}


def tune(desc, split, crowds, n_candidates=CANDIDATES_PER_METHOD, methods=TUNED, notes=None,
         log=print, control=None):
    """Every method's parameters on the tuning split (``crowds``: the split's crowds'
    demonstrations, in its order). Returns ``(params, record)``; ``record`` holds each
    candidate's validation successes, the episodes per method and the ties."""
    task = desc.task
    params = {k: dict(v) for k, v in DEFAULTS.items()}
    if control:
        params["crowdskill"]["control"] = control
    record = {"split": split.to_dict(), "candidates_per_method": n_candidates, "methods": {},
              "episodes": {}, "ties": {}}
    libs = {}

    def bar_for(name, n):
        return progress.bar(total=n * len(crowds) * split.n_starts, desc=f"tuning {name}",
                            unit="ep")

    def ours(p, ci):
        key = (ci, p["cell_size_factor"], p["segment_points"])
        if key not in libs:
            libs[key] = build_library(desc, crowds[ci], p)
        return make_controller(desc, libs[key], p, notes, f"tuning crowd {split.crowd_seeds[ci]}",
                               seed=split.crowd_seeds[ci])

    def search(name, cands, build):
        with bar_for(name, len(cands)) as bar:
            best, scores, used = grid_search(
                task, cands, lambda p, ci: Counted(build(p, ci), bar), split,
                desc.tuning_starts, log=log, name=name, prefer=coarser)
        top = max(s["successes"] for s in scores)
        tied = [s["params"] for s in scores if s["successes"] == top]
        return best, scores, used, tied

    if "crowdskill" in methods:
        best, s1, n1, tied1 = search("crowdskill cell size",
                                     candidates("crowdskill-cells", n=n_candidates,
                                                control=control), ours)
        s2, n2, tied2 = [], 0, []
        knobs = candidates("crowdskill-knobs", best, n=n_candidates, control=control)
        if knobs:
            alt, s2, n2, tied2 = search("crowdskill knobs", knobs, ours)
            if max(s["successes"] for s in s2) > max(s["successes"] for s in s1):
                best = alt  # a knob change must beat every cell size; a tie keeps the default
        params["crowdskill"] = best
        record["methods"]["crowdskill"] = s1 + s2
        record["episodes"]["crowdskill"] = n1 + n2
        top = max(s["successes"] for s in s1 + s2)
        tied = [s["params"] for s in s1 + s2 if s["successes"] == top]
        if len(tied) > 1:
            record["ties"]["crowdskill"] = tied
    shared = {}

    def baseline(name):
        def build(p, ci):
            if ci not in shared:  # the chosen crowdskill library and GP, for Sobol
                shared[ci] = make_methods(desc, crowds[ci], params, split.crowd_seeds[ci],
                                          which=("crowdskill",), notes=notes,
                                          tag=f", tuning crowd {split.crowd_seeds[ci]}"
                                          )[0]["crowdskill"]
            if name == "sobol":
                slib = sobol_library(desc, crowds[ci], params["crowdskill"], p,
                                     split.crowd_seeds[ci])
                return make_controller(desc, slib, params["crowdskill"], notes,
                                       f"sobol, tuning crowd {split.crowd_seeds[ci]}",
                                       hyper=shared[ci].hyper, seed=split.crowd_seeds[ci])
            return make_methods(desc, crowds[ci], {**params, name: p}, split.crowd_seeds[ci],
                                which=(name,))[0][name]
        return build

    for name in ("bc", "knn", "sobol"):
        if name in methods:
            best, sc, n, tied = search(name, candidates(name, n=n_candidates), baseline(name))
            params[name] = best
            record["methods"][name] = sc
            record["episodes"][name] = n
            if len(tied) > 1:
                record["ties"][name] = tied
    for k, v in record["ties"].items():
        log(f"TIE in {k}'s selection: {len(v)} candidates scored the same; the coarsest "
            f"library among them (cell-based methods), else the first listed, was taken: "
            f"{params[k]}")
    return params, record


class Counted:
    """A policy that counts its episodes on a progress bar (``reset`` once each)."""

    def __init__(self, policy, bar):
        self.policy, self.bar = policy, bar

    def reset(self, start):
        self.bar.update(1)
        self.policy.reset(start)

    def __call__(self, state, t):
        return self.policy(state, t)

    def __getattr__(self, name):  # decision, stats, ...
        return getattr(self.policy, name)
