"""``crowdskill tune ogbench``: every method's parameters for an OGBench dataset, chosen on
tasks of our own drawing on a tuning-seed dataset, the same budget of validation episodes
for each method (never the five evaluation tasks, never a test-seed dataset).

Tuning tasks (a rule written down before any method ran): the start cell uniform over the
maze's free cells, the goal cell uniform over the free cells at least half the maze's
largest breadth-first distance from it; starts and goals jittered by the environment.
On the cube's table: the cube's start and goal uniform over the table's sampling bounds,
at least 0.15 m apart (the official tasks' shortest move), on the table (z = 0.02 m).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..envs.ogbench import free_cells, grid_distances, spec, task_for
from ..evaluation import Provenance, TuningSplit, coarser, grid_search, write_result
from . import add_phases_argument, ogbench_data
from .ogbench_eval import (DEFAULTS, build_libraries, demonstrations, graph_search_applies,
                           make_policy)

DEFAULT_SEED = 100
# 0.25 since the cube: its tuning tasks went 0, 4 and 12 of 20 from 2x to 0.5x
CELL_FACTORS = (1.0, 0.5, 2.0, 0.25)


def _prefer(defaults):
    """How a tie is broken in one list of cell sizes and knob changes: the default knobs
    before a change of them (a change must win outright, as in the two-stage tunings of
    the bottle and the Gym tasks), then the coarser library (:func:`coarser`)."""
    knobs = {k: v for k, v in defaults.items() if k != "cell_size_factor"}
    return lambda p: (all(p.get(k) == v for k, v in knobs.items()), coarser(p))


def register(sub):
    p = sub.add_parser("ogbench", help="choose every method's parameters for OGBench datasets "
                                       "on tasks of our own drawing")
    p.add_argument("--dataset", nargs="+", required=True)
    p.add_argument("--dataset-seed", type=int, default=DEFAULT_SEED,
                   help="a tuning-range seed of the generated dataset tuned on")
    p.add_argument("--tasks", type=int, default=20, help="validation episodes per candidate")
    p.add_argument("--episodes", type=int, default=None,
                   help="training episodes of the generated dataset (default the official "
                        "number)")
    p.add_argument("--data", default="crowdskill-data/ogbench")
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/ogbench-tuning.json"))
    add_phases_argument(p)
    p.set_defaults(func=run)


def candidates(task=None):
    """The same number for every method; the defaults first (a tie goes to the coarsest
    library among the tied, then to the first listed:
    :func:`~crowdskill.evaluation.tuning.coarser`). Graph search only where it applies
    (:func:`~.ogbench_eval.graph_search_applies`: not on the cube, which has fewer
    controls than state dimensions, and phases)."""
    ours = DEFAULTS["crowdskill"]
    g = DEFAULTS["graph_search"]
    b = DEFAULTS["gcbc"]
    out = {
        "crowdskill": [{**ours, "cell_size_factor": f} for f in CELL_FACTORS] + [
            {**ours, "min_step": 0.0}, {**ours, "stall_seconds": None},
            {**ours, "lookahead": 5}, {**ours, "fallback_distance": 4.0}],
        "graph_search": [{**g, "cell_size_factor": f, "gain": k}
                         for k in (5.0, 2.5) for f in CELL_FACTORS],
        "gcbc": [{**b, "alpha": a, "samples": n} for n in (100_000, 50_000)
                 for a in (1e-4, 1e-5, 1e-3, 1e-2)],
    }
    if task is not None and graph_search_applies(task) is not True:
        del out["graph_search"]
    return out


TABLE = ((0.3, -0.3), (0.55, 0.3))  # the environment's object sampling bounds, m
MIN_MOVE = 0.15


def tuning_sampler(task):
    """``sampler(rng) -> start`` by the module's rule: ``{"init_ij", "goal_ij"}`` in a
    maze, ``{"init_xyzs", "goal_xyzs"}`` on the cube's table, a task's own where it
    draws them (the puzzle's buttons: ``task.tuning_sampler()``)."""
    if hasattr(task, "tuning_sampler"):
        return task.tuning_sampler()
    if task.maze_map is None:
        return _table_sampler()
    maze_map = task.maze_map
    free = free_cells(maze_map)
    dist = {c: grid_distances(maze_map, c) for c in free}
    reach = max(int(d.max()) for d in dist.values())

    def sample(rng):
        while True:   # a start walled in (the teleport maze has one) has no goal
            a = free[int(rng.integers(len(free)))]
            far = [tuple(int(v) for v in c) for c in np.argwhere(dist[a] >= reach / 2)]
            if far:
                return {"init_ij": a, "goal_ij": far[int(rng.integers(len(far)))]}
    return sample


def _table_sampler():
    lo, hi = np.array(TABLE)

    def sample(rng):
        while True:
            a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
            if np.linalg.norm(a - b) >= MIN_MOVE:
                return {"init_xyzs": [[*a, 0.02]], "goal_xyzs": [[*b, 0.02]]}
    return sample


def tune(dataset, seed, n_tasks, data_dir, log=print, phases="data", episodes=None):
    split = TuningSplit(crowd_seeds=(seed,), start_seed=seed, n_starts=n_tasks)
    task = task_for(dataset, phases)
    episodes = episodes or task.spec.episodes
    npz = Path(data_dir) / f"seed{seed}-{episodes}" / f"{dataset}.npz"
    if not npz.exists():
        log(f"{npz}: not found; generating its {episodes} episodes (and 10 % "
            "more for validation) from the published recipe first (`crowdskill data "
            f"ogbench {dataset} --seed {seed} --episodes {episodes} --out {npz.parent}` "
            "makes them ahead; the cube's 1,000 take about an hour of one core)")
        ogbench_data.write(npz.parent, dataset, episodes, seed)
    demos = demonstrations(task, npz)
    libs = {}

    def libraries(factor):
        if factor not in libs:
            libs[factor] = build_libraries(task, demos, factor=factor)[0]
        return libs[factor]

    def builder(name):
        def build(p, ci):
            return make_policy(name, task, libraries(p.get("cell_size_factor", 1.0)), demos,
                               p, seed=seed)
        return build

    chosen, record = {}, {}
    sampler = tuning_sampler(task)
    for name, cands in candidates(task).items():
        best, scores, used = grid_search(task, cands, builder(name), split, sampler, log=log,
                                         name=f"{dataset} {name}",
                                         prefer=_prefer(DEFAULTS[name]))
        chosen[name] = best
        record[name] = {"scores": scores, "episodes": used}
    for group in libs.values():
        for lib in group.values():
            lib.close()
    return chosen, record, split


def run(args):
    prov = Provenance(seeds={"tuning_dataset": args.dataset_seed,
                             "tuning_tasks": "role_rng('tuning', dataset seed, 0)"})
    out = {"chosen": {}, "record": {}, "rule": __doc__.split("Tuning tasks")[1].strip()}
    if args.json.exists():  # keep the other datasets' choices
        old = json.loads(args.json.read_text())
        out["chosen"], out["record"] = old.get("chosen", {}), old.get("record", {})
    for d in args.dataset:
        chosen, record, split = tune(d, args.dataset_seed, args.tasks, args.data,
                                     phases=args.phases, episodes=args.episodes)
        out["chosen"][d] = chosen
        out["record"][d] = {**record, "split": split.to_dict(), "commit": prov.commit,
                            "dirty": prov.dirty, "phases": args.phases,
                            "training_episodes": args.episodes or spec(d).episodes}
        write_result(args.json, out, prov)
    print(f"wrote {args.json}")
    return 0
