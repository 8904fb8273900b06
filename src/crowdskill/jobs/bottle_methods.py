"""The bottle puzzle's methods: crowdskill's library and controller, and the baselines,
each built from its parameters (``PARAMS``, chosen by ``crowdskill tune bottle`` on the
tuning split; see :mod:`crowdskill.jobs.bottle_tune`).

Every method sees the same features: the tool-frame yaw is left out (``RELATIVE``), since
the puzzle is symmetric about the bottle's axis.
"""
from __future__ import annotations

import numpy as np

from ..baselines import (BehaviourCloning, GoalConditionedBC, GraphSearch, KNNRegression,
                         OpenLoopRoute)
from ..cells import data_scale
from ..ensemble import PartitionEnsemble
from ..library import KnowledgeLibrary
from ..synthesis import SkillController
from .discretization import sobol_cells, sobol_spacing

FRAME = "tool"           # states seen from the tool: the puzzle is symmetric about the axis
RELATIVE = ("tool_rz",)  # ... so the yaw itself is no feature, for any method

# Every method's parameters: what `crowdskill tune bottle` chose
# (benchmarks/results/bottle-tuning.json; a test checks that they agree, and
# `crowdskill eval bottle --params PATH` reads another tuning run's choice).
PARAMS = {
    "crowdskill": {"cell_size_factor": 1.0, "segment_points": 5, "lookahead": 5,
                   "horizon": 12, "min_step": 0.01, "stall_seconds": 1.0,
                   "fallback_distance": 4.0, "partitions": 3, "allocation": "arrival",
                   "control": "gp", "rho": 1.0},
    # the median data scale of the tuning crowds: a library that starts empty (the
    # service's) has no data to measure
    "reference_data_scale": 0.02231,
    "bc": {"hidden": [64, 64], "alpha": 1e-4, "max_iter": 200},
    "knn": {"k": 1, "scale": "standard"},
    "sobol": {"cells": 1 << 12, "spacing": 2.0},
    "gcbc": {"hidden": [256, 256], "alpha": 1e-4, "max_iter": 30},
    "graph_search": {"horizon": 4, "cell_size_factor": 1.0},
}
# goal-conditioned BC's training points (hindsight goals) drawn from the crowd's 50
# episodes (about 30,000 points): a fixed budget, stated with its result
GCBC_SAMPLES = 50_000


def cell_size(space, demos, params):
    """The cell size for these demonstrations: ``params["cell_size"]`` if given, else
    ``cell_size_factor`` times their data scale (the documented rule,
    :func:`crowdskill.cells.data_scale`)."""
    if params.get("cell_size") is not None:
        return float(params["cell_size"])
    return params["cell_size_factor"] * data_scale(space, [d.states for d in demos],
                                                   params["segment_points"])


def empty_library_params(params=PARAMS):
    """Cell size and segment length for a bottle library that starts without data."""
    p = params["crowdskill"]
    return {"cell_size": p["cell_size_factor"] * params["reference_data_scale"],
            "segment_points": p["segment_points"]}


def build_library(space, controls, demos, params, path=None, preallocated=None):
    """The knowledge library of ``demos`` with crowdskill's ``params`` (``allocation``:
    the library's, "cover" unless given)."""
    lib = KnowledgeLibrary(space, controls, cell_size=cell_size(space, demos, params),
                           segment_points=params["segment_points"], path=path,
                           preallocated=preallocated,
                           allocation=params.get("allocation", "cover"))
    lib.add_many(demos)
    return lib


def _controller_kw(params):
    return dict(lookahead=params["lookahead"], horizon=params["horizon"], relative=RELATIVE,
                min_step=params["min_step"], stall_seconds=params["stall_seconds"],
                fallback_distance=params["fallback_distance"],
                control=params.get("control", "gp"), rho=params.get("rho", 1.0))


def make_controller(lib, goal, params, hyper=None, seed=0):
    """The bottle's controller (see docs/design.md for the measurements behind each
    choice): the yaw relative, targets only from archived points that move, stalled
    routes give way; over ``params["partitions"]`` partitions of the library's data
    (:class:`~crowdskill.ensemble.PartitionEnsemble`) when the cells come from the data
    (one otherwise: pre-allocated cells)."""
    kw = _controller_kw(params)
    k = params.get("partitions", 1)
    if k > 1 and lib.preallocated is None:
        return PartitionEnsemble.from_library(lib, goal, k, seed=seed, hyper=hyper, **kw)
    return SkillController(lib, goal, hyper=hyper, seed=seed, **kw)


def crowd_controller(task, env, crowd, n_demos=50):
    """The library and controller of one crowd's ``n_demos`` demonstrations, with
    crowdskill's evaluation parameters (the cell size from that crowd's data): what the
    benchmarks that time bottle episodes run. Returns ``(lib, controller)``."""
    from ..mentors.bottle import crowd_demonstrations
    demos = crowd_demonstrations(env, n_demos, seed=crowd)
    p = {**PARAMS["crowdskill"]}
    p["cell_size"] = cell_size(task.space, demos, p)
    lib = build_library(task.space, task.controls, demos, p)
    return lib, make_controller(lib, task.goal, p, seed=crowd)


def make_open_loop(lib, goal, params, hyper=None):
    """The open-loop baseline: crowdskill's first route on this library, played by time."""
    return OpenLoopRoute(SkillController(lib, goal, replan_period=np.inf, hyper=hyper,
                                         **_controller_kw(params)))


def sobol_library(space, controls, demos, params, sobol, seed=0):
    """The earlier method's library: ``sobol["cells"]`` Sobol centres over the box (the
    relative dimensions at their range's centre: they are no feature), with cell size
    ``sobol["spacing"]`` times the centres' median nearest-neighbour spacing, so that
    every state of the box lies about a cell size from a centre and routes can form."""
    centres = sobol_cells(space, sobol["cells"], seed, fixed=RELATIVE)
    t = sobol["spacing"] * sobol_spacing(space, centres, ignore=RELATIVE)
    return build_library(space, controls, demos, {**params, "cell_size": t},
                         preallocated=centres)


# the paper's configuration, crowdskill's default before model-based control (f68fecf):
# first-come cells, three partitions, the inverse GP everywhere ("crowdskill_gp")
PAPER = {"allocation": "arrival", "partitions": 3, "control": "gp"}
BASELINES = ("crowdskill_gp", "bc", "bc_success_only", "knn", "gcbc", "graph_search",
             "open_loop", "sobol")


def make_baselines(space, controls, demos, lib, goal, ctrl, params=PARAMS, seed=0,
                   which=BASELINES):
    """The baselines as policies, fitted on the same demonstrations: the paper's
    configuration (``PAPER``: first-come cells of the same size, three partitions, the
    inverse GP everywhere; crowdskill's other knobs), BC on
    all and on the successful demonstrations, k-NN, goal-conditioned BC (hindsight
    goals), plain graph search on crowdskill's cells (the route's archived controls by
    nearest neighbour), crowdskill's route played open loop (no re-synthesis), and
    crowdskill's controller on Sobol cells."""
    ours = params["crowdskill"]
    out = {}
    succ = [d for d in demos if d.outcome == "success"]
    for name in which:
        if name in ("bc", "bc_success_only"):
            data = demos if name == "bc" else succ
            out[name] = BehaviourCloning(space, controls, ignore=RELATIVE, seed=seed,
                                         **params["bc"]).fit(data)
        elif name == "knn":
            out[name] = KNNRegression(space, controls, ignore=RELATIVE, **params["knn"]).fit(demos)
        elif name == "crowdskill_gp":
            p = {**ours, **PAPER, "cell_size": lib.cell_size}
            out[name] = make_controller(build_library(space, controls, demos, p), goal, p,
                                        hyper=ctrl.hyper, seed=seed)
        elif name == "gcbc":
            out[name] = GoalConditionedBC(space, controls, ignore=RELATIVE, seed=seed,
                                          goal_dims=goal.dims, samples=GCBC_SAMPLES,
                                          **_mlp(params["gcbc"])).fit(demos)
            out[name].set_goal(goal)
        elif name == "graph_search":
            g = params["graph_search"]
            glib = lib if g["cell_size_factor"] == 1.0 else build_library(
                space, controls, demos, {**ours, "cell_size": lib.cell_size
                                         * g["cell_size_factor"]})
            out[name] = GraphSearch(glib, steer="replay", horizon=g["horizon"])
            out[name].set_goal(goal)
        elif name == "open_loop":
            out[name] = make_open_loop(lib, goal, ours, hyper=ctrl.hyper)
        elif name == "sobol":
            slib = sobol_library(space, controls, demos, ours, params["sobol"], seed)
            out[name] = make_controller(slib, goal, ours, hyper=ctrl.hyper)
        else:
            raise ValueError(f"unknown baseline {name!r}")
    return out


def _mlp(p):
    return {"hidden": tuple(p["hidden"]), "alpha": p["alpha"], "max_iter": p["max_iter"]}


def nearest_demo(space, demos, states, cell_size, ignore=RELATIVE):
    """For each state, the distance to the nearest state of *any* demonstration
    (successes and failures), in cell sizes, and the per-dimension gaps (in cell sizes,
    normalised units) to that state. The ``ignore`` dimensions do not count."""
    from scipy.spatial import cKDTree

    from ..baselines import Features
    f = Features(space, ignore)
    D = f(np.vstack([d.states for d in demos]))
    Q = f(np.asarray(states))
    dist, idx = cKDTree(D).query(Q)
    gaps = np.abs(Q - D[idx]) / cell_size
    return dist / cell_size, gaps
