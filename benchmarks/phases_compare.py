"""Phases from the data against the hand-written ones, on a tuning-seed cube dataset and
tasks of our own drawing (``tune ogbench``'s sampler): crowdskill at each cell-size
factor, the same episodes for both. A development check, never a test seed.

    python benchmarks/phases_compare.py NPZ SEED OUT.json [--tasks 50] [--factors 0.25 0.5 1]
"""
import argparse
import json
from pathlib import Path

from crowdskill.envs.ogbench import task_for
from crowdskill.evaluation import Provenance, TuningSplit, grid_search, write_result
from crowdskill.jobs.ogbench_eval import DEFAULTS, build_libraries, demonstrations, make_policy
from crowdskill.jobs.ogbench_tune import tuning_sampler

DATASET = "cube-single-play-v0"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("npz", type=Path)
    ap.add_argument("seed", type=int, help="the dataset's (tuning) seed: the tasks' stream")
    ap.add_argument("out", type=Path)
    ap.add_argument("--tasks", type=int, default=50)
    ap.add_argument("--factors", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--phases", nargs="+", default=["data", "hand"])
    args = ap.parse_args()
    split = TuningSplit(crowd_seeds=(args.seed,), start_seed=args.seed, n_starts=args.tasks)
    prov = Provenance(seeds={"dataset": args.seed, "tasks": "role_rng('tuning', seed, 0)"})
    out = {"dataset": str(args.npz), "split": split.to_dict(), "phases": {}}
    for ph in args.phases:
        task = task_for(DATASET, ph)
        demos = demonstrations(task, args.npz)
        libs = {f: build_libraries(task, demos, factor=f) for f in args.factors}
        cands = [{**DEFAULTS["crowdskill"], "cell_size_factor": f} for f in args.factors]
        _, scores, _ = grid_search(
            task, cands, lambda p, ci: make_policy("crowdskill", task,
                                                   libs[p["cell_size_factor"]][0], demos, p,
                                                   seed=args.seed),
            split, tuning_sampler(task), name=f"{DATASET} {ph}")
        out["phases"][ph] = {"scores": scores,
                             "libraries": {str(f): i for f, (_, i) in libs.items()},
                             "finder": getattr(task, "phase_report", None)}
        write_result(args.out, out, prov)


if __name__ == "__main__":
    main()
