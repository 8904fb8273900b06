"""``crowdskill eval gym``: crowdskill against baselines on Gymnasium tasks, learned from
a crowd, on the evaluation harness (``docs/gym-protocol.md``).

A task is built in (``--env Pendulum-v1 | InvertedPendulum-v5`` with ``--crowd noisy |
partial``; crowds in :mod:`crowdskill.mentors.gym_crowds`) or a user's task description
(``--task module:function``, a :class:`crowdskill.envs.gym_tasks.TaskDescription`).
Seeds by role: every method's parameters are chosen on the tuning crowds
(``--tuning-seeds``) and tuning starts, with the same budget of validation episodes
(:mod:`crowdskill.jobs.gym_methods`); then the evaluation crowd ``--seed S`` is run once
from its starts, drawn from the evaluation stream of S.
"""
from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

from .. import progress
from ..envs.gym_tasks import TASKS, TaskDescription
from ..evaluation import (Provenance, TuningSplit, evaluate, ledger, parallel, starts_for,
                          write_result)
from ..evaluation.seeds import role_of
from . import add_control_argument
from . import gym_methods as gm
from .gym_oracle import upper_bound

EVAL_SEED = 10_000         # the default evaluation crowd: a test seed
QUICK_SEED = 1             # a smoke test's crowd: a tuning seed (not a tuning crowd)
TUNING_SEEDS = (100,)
TUNING_STARTS = 10
BY_DEMOS = (10, 20)


def register(sub):
    p = sub.add_parser("gym", help="crowdskill vs BC, k-NN, replay, open loop, Sobol cells "
                                   "on Gymnasium tasks (built in, or --task module:function)")
    p.add_argument("--env", default="Pendulum-v1", choices=sorted(TASKS))
    p.add_argument("--crowd", default="partial", choices=["noisy", "partial"])
    p.add_argument("--task", default=None, metavar="MODULE:FUNCTION",
                   help="a user's task description (module or path/to/file.py, and a function "
                        "returning a TaskDescription); replaces --env and --crowd")
    p.add_argument("--starts", type=int, default=50, help="evaluation starts")
    p.add_argument("--seed", type=int, default=None,
                   help="the evaluation crowd S, with its starts from the evaluation stream "
                        f"of S (default {EVAL_SEED}, a test seed; --quick: {QUICK_SEED}, a "
                        "tuning seed: a smoke test sees no test data)")
    p.add_argument("--tuning-seeds", type=int, nargs="+", default=list(TUNING_SEEDS),
                   help="tuning crowds (tuning seeds 0-9999 only)")
    p.add_argument("--tuning-starts", type=int, default=None,
                   help=f"validation starts per tuning crowd (default {TUNING_STARTS}; "
                        "--quick: 3)")
    p.add_argument("--candidates", type=int, default=None,
                   help=f"candidates per method (default {gm.CANDIDATES_PER_METHOD}; --quick: 2)")
    p.add_argument("--methods", nargs="+", default=list(gm.ALL), choices=list(gm.ALL))
    add_control_argument(p, "chosen on the tuning split with the other knobs")
    p.add_argument("--quick", action="store_true",
                   help="10 starts, 3 tuning starts, 2 candidates per method, no demonstration "
                        "sweep")
    p.add_argument("--no-sweep", action="store_true", help="no demonstrations sweep")
    parallel.add_argument(p)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plots", type=Path, default=None)
    p.set_defaults(func=run)


def _task_module(spec):
    """The module ``--task`` loaded (a worker elsewhere gets it by value)."""
    name = spec.rsplit(":", 1)[0]
    return sys.modules[Path(name).stem if name.endswith(".py") or "/" in name else name]


def load_task(spec):
    """The TaskDescription returned by ``module:function`` (the module imported from the
    current directory or ``sys.path``, or a ``.py`` file's path)."""
    if ":" not in spec:
        raise SystemExit(f"--task {spec!r}: expected MODULE:FUNCTION")
    mod_name, fn_name = spec.rsplit(":", 1)
    if mod_name.endswith(".py") or "/" in mod_name:
        path = Path(mod_name)
        if not path.exists():
            raise SystemExit(f"--task: no file {path}")
        s = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(s)
        sys.modules[path.stem] = mod
        s.loader.exec_module(mod)
    else:
        if "" not in sys.path and str(Path.cwd()) not in sys.path:
            sys.path.insert(0, str(Path.cwd()))
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name != mod_name.split(".")[0] and e.name != mod_name:
                raise  # the task's own import failed: its traceback is the user's help
            raise SystemExit(f"--task: no module {mod_name!r} here or on sys.path") from None
    fn = getattr(mod, fn_name, None)
    if fn is None:
        raise SystemExit(f"--task: {mod_name} has no {fn_name!r}")
    desc = fn()
    if isinstance(desc, dict):
        desc = TaskDescription(**desc)
    if not isinstance(desc, TaskDescription):
        raise SystemExit(f"--task: {spec} returned {type(desc).__name__}, not a TaskDescription")
    return desc


def evaluation_seed(args):
    """The evaluation crowd: ``--seed``, else a test seed, or for ``--quick`` (a smoke
    test) a tuning seed."""
    if args.seed is not None:
        return int(args.seed)
    return QUICK_SEED if args.quick else EVAL_SEED


def run(args):
    if args.task:
        desc = load_task(args.task)
    else:
        from ..mentors.gym_crowds import builtin
        desc = builtin(args.env, args.crowd)
    parallel.from_args(args, [_task_module(args.task)] if args.task else [])
    task = desc.task
    quick = args.quick
    n_starts = 10 if quick and args.starts == 50 else args.starts
    n_cand = args.candidates or (2 if quick else gm.CANDIDATES_PER_METHOD)
    split = TuningSplit(args.tuning_seeds, n_starts=args.tuning_starts or (3 if quick else
                                                                           TUNING_STARTS))
    seed = evaluation_seed(args)
    if seed in split.crowd_seeds:
        print(f"WARNING evaluation crowd {seed} is a tuning crowd: the result is in-sample")
    prov = Provenance(seeds={
        "evaluation_crowd": seed, "evaluation_crowd_role": role_of(seed, "undocumented"),
        "evaluation_starts": {"seed": seed, "stream": "evaluation", "n": n_starts},
        "episode_reset_seeds": [seed, seed + n_starts - 1],
        "tuning": split.to_dict(),
        "streams": "numpy default_rng([role tag, seed, index]); tags tuning=1, evaluation=2"})
    notes = gm.Notes()
    tuned = [m for m in gm.TUNED if m in args.methods or (m == "crowdskill" and any(
        x in args.methods for x in ("open_loop", "sobol")))]

    crowds = []
    for s in split.crowd_seeds:
        crowds.append(desc.crowd(s))
        f = sum(d.outcome != "success" for d in crowds[-1])
        print(f"tuning crowd {s}: {len(crowds[-1])} demonstrations, {f} failed")
    params, validation = gm.tune(desc, split, crowds, n_cand, tuned, notes,
                                 control=args.control)

    demos = desc.crowd(seed)
    fails = sum(d.outcome != "success" for d in demos)
    starts = starts_for("evaluation", seed, n_starts, desc.starts)
    p = params["crowdskill"]
    scale = gm.data_scale(task.space, [d.states for d in demos], p["segment_points"])
    print(f"{desc.name}, {desc.crowd_name} crowd {seed}: {len(demos)} demonstrations, {fails} "
          f"failed ({fails / max(len(demos), 1):.0%}); {n_starts} evaluation starts")
    pol, lib = gm.make_methods(desc, demos, params, seed, which=args.methods, notes=notes)
    if lib is not None:
        print(f"library: {lib.n_cells} cells, {lib.stats()['segments']} segments, cell size "
              f"{lib.cell_size:.4g} ({p['cell_size_factor']:g} x data scale {scale:.4g})")
    env = task.make_env()
    with progress.bar(total=len(pol) * n_starts, desc="episodes", unit="ep") as bar:
        res = evaluate(task, pol, starts, seed=seed, bar=bar, env=env)
    methods = {k: v.to_dict() for k, v in res.items()}
    if "crowdskill" in pol:
        st = pol["crowdskill"].stats()
        methods["crowdskill"].update(resynth_p50_ms=st["resynth_p50_ms"],
                                     resynth_p99_ms=st["resynth_p99_ms"])
    for k, v in methods.items():
        if v["fallback_reasons"].get("goal has no cell"):
            notes.add(k, f"fell back at {v['fallback_reasons']['goal has no cell']} steps: "
                         "the goal has no cell")
    report = {"env": task.env_id, "task": desc.name, "crowd": desc.crowd_name,
              "starts": n_starts, "demos": len(demos), "demo_failures": fails,
              "cells": lib.n_cells if lib is not None else None,
              "cell_size": lib.cell_size if lib is not None else None,
              "cell_size_factor": p["cell_size_factor"], "data_scale": scale,
              "segment_points": p["segment_points"], "params": params,
              "validation": validation, "methods": methods, "warnings": list(notes)}
    if desc.segment_oracle is not None:
        report["upper_bound"] = {"evaluation": upper_bound(desc, demos, starts, seed, env),
                                 "tuning": upper_bound(desc, crowds[0], split.starts(
                                     desc.tuning_starts, 0), 0, env)}
    sweep = {}
    if not (quick or args.no_sweep):
        keep = [m for m in ("crowdskill", "bc", "knn") if m in args.methods]
        for n in BY_DEMOS:
            if n >= len(demos):
                continue
            pol_n, _ = gm.make_methods(desc, demos[:n], params, seed, which=keep, notes=notes,
                                       tag=f", first {n} demonstrations")
            with progress.bar(total=len(pol_n) * n_starts, desc=f"{n} demos", unit="ep") as bar:
                r = evaluate(task, pol_n, starts, seed=seed, bar=bar, env=env)
            sweep[n] = {k: v.successes for k, v in r.items()}
        sweep[len(demos)] = {k: methods[k]["successes"] for k in keep}
        report["by_demos"] = {str(k): v for k, v in sweep.items()}
    _print(report, n_starts)
    ledger.record(args.json, f"gym:{desc.name}:{desc.crowd_name}", seed,
                  {k: v["successes"] for k, v in methods.items()}, prov)
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    if sweep:
        folder = Path(args.plots or (args.json.parent if args.json else "out"))
        print(f"wrote {_plot_sweep(sweep, desc.name, desc.crowd_name, n_starts, folder)}")
    return 0


def _modes(v):
    n = sum(v["modes"].values()) or 1
    return ", ".join(f"{k} {c / n:.0%}" for k, c in sorted(v["modes"].items(),
                                                          key=lambda kv: -kv[1]))


def _print(report, n_starts):
    res = report["methods"]
    print(f"\n  {'method':<16} {'successes':>10} {'mean return':>12} {'control Hz':>11}  modes")
    for k, v in res.items():
        print(f"  {k:<16} {v['successes']:>6}/{n_starts:<3} {v['mean_return']:>12.1f} "
              f"{v['control_hz']:>11.0f}  {_modes(v)}")
    ub = report.get("upper_bound")
    if ub:
        e = ub["evaluation"]
        print(f"  upper bound (BC / k-NN on the oracle's right segments): "
              f"{e.get('successes')}/{e.get('starts')} (tuning: {ub['tuning'].get('successes')}/"
              f"{ub['tuning'].get('starts')})")
    if "crowdskill" in res and len(res) > 1:
        best_base = max(v["successes"] for k, v in res.items() if k != "crowdskill")
        print(f"  crowdskill - best baseline: {res['crowdskill']['successes'] - best_base:+d} "
              f"of {n_starts}")
    for w in report["warnings"]:
        print(f"  WARNING {w}")


def _plot_sweep(sweep, name, crowd, n_starts, folder):
    from ..plots import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ns = sorted(sweep)
    for m in ("crowdskill", "bc", "knn"):
        ax.plot(ns, [sweep[n].get(m, 0) / n_starts for n in ns], marker="o", label=m)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{name}, {crowd} crowd")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"gym-{name}-{crowd}.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
