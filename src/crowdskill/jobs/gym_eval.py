"""``crowdskill eval gym``: crowdskill against baselines on unmodified Gymnasium tasks,
learned from a simulated crowd (see :mod:`crowdskill.mentors.gym_crowds`)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import progress
from ..baselines import BehaviourCloning, KNNRegression, NearestReplay
from ..envs.gym_tasks import TASKS
from ..library import KnowledgeLibrary
from ..mentors.gym_crowds import crowd_demonstrations
from ..synthesis import SkillController
from .discretization import sobol_cells

# cell size (normalised), points per segment and GP lookahead (points) for each task;
# the cell size is then chosen among CELL_SIZES on validation starts (see select_cell_size)
LIBRARY = {"Pendulum-v1": (0.03, 5, 3), "InvertedPendulum-v5": (0.05, 5, 3)}
CELL_SIZES = (0.02, 0.025, 0.03, 0.04, 0.05)
VALIDATION_STARTS = 10


def register(sub):
    p = sub.add_parser("gym", help="crowdskill vs BC, k-NN, replay, open loop, Sobol cells "
                                   "on Gymnasium tasks")
    p.add_argument("--env", default="Pendulum-v1", choices=sorted(TASKS))
    p.add_argument("--crowd", default="partial", choices=["noisy", "partial"])
    p.add_argument("--starts", type=int, default=50)
    p.add_argument("--quick", action="store_true", help="10 starts, no demonstration sweep")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plots", type=Path, default=None)
    p.set_defaults(func=run)


def build_library(task, demos, preallocated=None, cell_size=None):
    t, sp, _ = LIBRARY[task.env_id]
    lib = KnowledgeLibrary(task.space, task.controls, cell_size=cell_size or t,
                           segment_points=sp, preallocated=preallocated)
    for d in demos:
        lib.add(d)
    return lib


def episode(task, env, policy, start, seed, reset=None):
    """Run one episode; returns (success, return, seconds spent in the policy, steps)."""
    obs = task.reset(env, start, seed=seed)
    if reset:
        reset(start)
    X, ret, spent, term = [], 0.0, 0.0, False
    dt = env.unwrapped.dt
    for k in range(task.steps):
        x = task.obs_to_state(obs)
        X.append(x)
        t0 = time.perf_counter()
        u = policy(x, k * dt)
        spent += time.perf_counter() - t0
        obs, r, term, trunc, _ = env.step(np.asarray(u, np.float32))
        ret += float(r)
        if term:
            break
    return task.success(np.array(X), term, len(X)), ret, spent, len(X)


def evaluate(task, policies, starts, seed=0, bar=None):
    env = task.make()
    out = {}
    for name, (policy, reset) in policies.items():
        ok, rets, spent, steps = 0, [], 0.0, 0
        for i, s in enumerate(starts):
            succ, ret, sp, n = episode(task, env, policy, s, seed + i, reset)
            ok += succ
            rets.append(ret)
            spent += sp
            steps += n
            if bar:
                bar.update(1)
        out[name] = {"successes": int(ok), "mean_return": float(np.mean(rets)),
                     "control_hz": float(steps / max(spent, 1e-9))}
    return out


def select_cell_size(task, demos, seed=0, log=print):
    """The cell size with the most successes on validation starts drawn apart from the
    evaluation starts (a different seed): model selection on the crowd's own task, never
    on the evaluation starts."""
    rng = np.random.default_rng(20_000 + seed)
    val = [task.eval_start(rng) for _ in range(VALIDATION_STARTS)]
    la = LIBRARY[task.env_id][2]
    best, scores = None, {}
    for t in CELL_SIZES:
        lib = build_library(task, demos, cell_size=t)
        if not lib._segments:
            continue
        c = SkillController(lib, task.goal, replan_period=0.0, lookahead=la, seed=seed)
        scores[t] = evaluate(task, {"v": (c, lambda s: c.reset())}, val, seed + 77)["v"]["successes"]
        if best is None or scores[t] > scores[best]:
            best = t
    log(f"cell size on {VALIDATION_STARTS} validation starts: "
        + ", ".join(f"t={t}: {n}" for t, n in scores.items()) + f" -> t = {best}")
    return best, scores


def methods(task, demos, seed=0, cell_size=None):
    """The policies compared, each as (policy(state, t), reset(start) or None)."""
    lib = build_library(task, demos, cell_size=cell_size)
    la = LIBRARY[task.env_id][2]
    ours = SkillController(lib, task.goal, replan_period=0.0, lookahead=la, seed=seed)
    open_loop = SkillController(lib, task.goal, replan_period=None, hyper=ours.hyper,
                                lookahead=la)
    sobol_lib = build_library(task, demos, preallocated=sobol_cells(task.space, lib.n_cells, seed))
    sobol = SkillController(sobol_lib, task.goal, replan_period=0.0, hyper=ours.hyper,
                            lookahead=la)
    succ = [d for d in demos if d.outcome == "success"]
    bc = BehaviourCloning(task.space, task.controls, seed=seed).fit(demos)
    replay = NearestReplay(task.space, task.controls, demos)
    pol = {
        "crowdskill": (ours, lambda s: ours.reset()),
        "bc": (bc, None),
        "bc_success_only": (BehaviourCloning(task.space, task.controls, seed=seed).fit(succ)
                            if succ else None, None),
        "knn": (KNNRegression(task.space, task.controls).fit(demos), None),
        "replay": (replay, replay.reset),
        "open_loop": (open_loop, lambda s: open_loop.reset()),
        "sobol": (sobol, lambda s: sobol.reset()),
    }
    pol = {k: v for k, v in pol.items() if v[0] is not None}
    return pol, lib, ours


def run(args):
    task = TASKS[args.env]()
    n_starts = 10 if args.quick else args.starts
    rng = np.random.default_rng(10_000 + args.seed)
    starts = [task.eval_start(rng) for _ in range(n_starts)]
    demos = crowd_demonstrations(task, args.crowd, seed=args.seed)
    fails = sum(d.outcome != "success" for d in demos)
    print(f"{task.env_id}, {args.crowd} crowd: {len(demos)} demonstrations from 10 mentors, "
          f"{fails} failed ({fails / len(demos):.0%}); {n_starts} evaluation starts")
    t_sel, val_scores = select_cell_size(task, demos, args.seed)
    pol, lib, ours = methods(task, demos, args.seed, cell_size=t_sel)
    print(f"library: {lib.n_cells} cells, {lib.stats()['segments']} segments")
    with progress.bar(total=len(pol) * n_starts, desc="episodes", unit="ep") as bar:
        res = evaluate(task, pol, starts, args.seed, bar)
    ours_stats = ours.stats()
    res["crowdskill"].update(resynth_p50_ms=ours_stats["resynth_p50_ms"],
                             resynth_p99_ms=ours_stats["resynth_p99_ms"])
    report = {"env": task.env_id, "crowd": args.crowd, "starts": n_starts, "demos": len(demos),
              "demo_failures": fails, "cells": lib.n_cells, "cell_size": t_sel,
              "validation": {str(k): v for k, v in val_scores.items()}, "methods": res}
    sweep = {}
    if not args.quick:
        for n in (10, 20):
            pol_n, _, _ = methods(task, demos[:n], args.seed, cell_size=t_sel)
            keep = {k: pol_n[k] for k in ("crowdskill", "bc", "knn") if k in pol_n}
            sweep[n] = {k: v["successes"] for k, v in evaluate(task, keep, starts, args.seed).items()}
        sweep[len(demos)] = {k: res[k]["successes"] for k in ("crowdskill", "bc", "knn")}
        report["by_demos"] = sweep
    print(f"\n  {'method':<16} {'successes':>10} {'mean return':>12} {'control Hz':>11}")
    for k, v in res.items():
        print(f"  {k:<16} {v['successes']:>6}/{n_starts:<3} {v['mean_return']:>12.1f} "
              f"{v['control_hz']:>11.0f}")
    best_base = max(v["successes"] for k, v in res.items() if k != "crowdskill")
    print(f"  crowdskill - best baseline: {res['crowdskill']['successes'] - best_base:+d} "
          f"of {n_starts}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    if sweep:
        p = _plot_sweep(sweep, task.env_id, args.crowd, n_starts,
                        Path(args.plots or (args.json.parent if args.json else "out")))
        print(f"wrote {p}")
    return 0


def _plot_sweep(sweep, env_id, crowd, n_starts, folder):
    from ..plots import _plt
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ns = sorted(sweep)
    for m in ("crowdskill", "bc", "knn"):
        ax.plot(ns, [sweep[n].get(m, 0) / n_starts for n in ns], marker="o", label=m)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{env_id}, {crowd} crowd")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"gym-{env_id}-{crowd}.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
