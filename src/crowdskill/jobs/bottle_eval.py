"""``crowdskill eval bottle``: the bottle puzzle end to end (paper §5), on as many crowds
as asked. Per crowd: a failing crowd's 50 demonstrations -> a library -> autonomous
solving with online re-synthesis from two start families no demonstration begins from
-> the baselines on the same starts -> rounds of self-practice; optionally the success
against the cell size. Results go to one JSON (written after every crowd, so a long run
can be resumed) and a report with plots.

Seeds by role (:mod:`crowdskill.evaluation.seeds`): crowd seeds and start seeds are
given; evaluation, practice and tuning starts come from differently tagged streams.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import progress
from ..envs.bottle import BottleTask
from ..evaluation import (Provenance, evaluate, ledger, parallel, starts_for, summarise,
                          write_result)
from ..evaluation.graph import graph_report
from ..evaluation.seeds import DEFAULT_TEST_CROWDS, role_of
from ..mentors.bottle import beneath_start, crowd_demonstrations, turned_start
from . import add_control_argument, bottle_report
from .bottle_methods import (BASELINES, FRAME, PARAMS, build_library, cell_size,
                             make_baselines, make_controller, nearest_demo)

START_FAMILIES = {"beneath": beneath_start, "turned": turned_start}
SWEEP_FACTORS = (0.8, 0.9, 1.0, 1.1, 1.25)
N_DEMOS = 50


def register_eval(sub):
    p = sub.add_parser("bottle", help="autonomous bottle-puzzle solving from starts no "
                                      "demonstration begins from, on one or more crowds, "
                                      "with baselines and self-practice")
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p):
    """The bottle evaluation's options on parser ``p`` (``eval bottle`` and the main job,
    ``demo bottle``, share them)."""
    p.add_argument("--starts", type=int, default=None,
                   help="starts per family (default 10; --full and --crowds: 50)")
    p.add_argument("--full", action="store_true", help="50 starts, 3 self-practice rounds")
    p.add_argument("--rounds", type=int, default=None,
                   help="self-practice rounds (default 1; --crowds: 2; --full: 3)")
    p.add_argument("--out", default="crowdskill-data/bottle", help="libraries, report, figures")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--seed", type=int, default=0,
                   help="shorthand for one crowd S with its evaluation starts from S")
    p.add_argument("--crowds", type=int, default=None,
                   help=f"evaluate N crowds (default seeds {DEFAULT_TEST_CROWDS[0]}, ...: test "
                        "seeds no tuning has used)")
    p.add_argument("--crowd-seeds", type=int, nargs="+", default=None)
    p.add_argument("--start-seed", type=int, default=None,
                   help="evaluation starts from this seed (default: each crowd's own seed; "
                        "with --library, 0, a tuning seed)")
    p.add_argument("--cell-size-sweep", action="store_true",
                   help="success at 0.8 ... 1.25 x the cell size, on the first two crowds")
    p.add_argument("--no-baselines", action="store_true")
    p.add_argument("--resume", action="store_true",
                   help="keep the crowds already in --json (same commit and settings)")
    p.add_argument("--quick", action="store_true",
                   help="3 starts per family, 1 round, k-NN and BC only: a smoke test")
    p.add_argument("--params", type=Path, default=None,
                   help="every method's parameters from this `crowdskill tune bottle` JSON "
                        "(its 'chosen'; default: the built-in PARAMS)")
    add_control_argument(p, "the tuned parameters' (the paper's configuration is reported "
                            "beside as the baseline crowdskill_gp)")
    p.add_argument("--library", default=None, metavar="PATH|NAME",
                   help="evaluate this stored library (a file, or a library name with "
                        "--store), the crowd the service collected, instead of simulated "
                        "crowds: crowdskill only, --starts per family (default 50)")
    p.add_argument("--store", default=None, metavar="postgresql://...",
                   help="with --library: the library of that name on this server")
    parallel.add_argument(p)
    p.add_argument("--jobs", type=int, default=1,
                   help="crowds evaluated at once, one process each (success counts do not "
                        "change; timings are then taken beside each other)")


def _plan(args):
    """Crowd seeds, starts, rounds and options from the command line."""
    if args.crowd_seeds:
        seeds = list(args.crowd_seeds)
    elif args.crowds:
        if args.crowds > len(DEFAULT_TEST_CROWDS):
            seeds = list(range(DEFAULT_TEST_CROWDS[0], DEFAULT_TEST_CROWDS[0] + args.crowds))
        else:
            seeds = list(DEFAULT_TEST_CROWDS[:args.crowds])
    else:
        seeds = [args.seed]
    many = bool(args.crowds or args.crowd_seeds)
    n = args.starts or (3 if args.quick else 50 if (args.full or many) else 10)
    rounds = args.rounds if args.rounds is not None else (
        1 if args.quick else 3 if args.full else 2 if many else 1)
    baselines = () if args.no_baselines else (
        ("bc", "knn") if args.quick else BASELINES)
    params = _params(args.params)
    if getattr(args, "control", None):
        params = {**params, "crowdskill": {**params["crowdskill"], "control": args.control}}
    return {"crowd_seeds": seeds, "start_seed": args.start_seed, "starts": n, "rounds": rounds,
            "baselines": list(baselines), "sweep": bool(args.cell_size_sweep),
            "params": params,
            "params_from": str(args.params) if args.params else
            "built-in PARAMS (the tuning output)"}


def _params(path):
    """PARAMS, or the parameters a tuning run chose (``--params``: its JSON's "chosen",
    checked to name every method PARAMS names)."""
    if path is None:
        return PARAMS
    try:
        chosen = json.loads(Path(path).read_text()).get("chosen")
    except (OSError, ValueError, AttributeError) as e:
        raise SystemExit(f"--params {path}: not a readable tuning JSON ({e})") from None
    if not isinstance(chosen, dict) or set(chosen) != set(PARAMS):
        raise SystemExit(f"--params {path}: expected a 'chosen' object with the keys "
                         f"{sorted(PARAMS)} (the output of `crowdskill tune bottle`)")
    return chosen


def _start_seed(plan, crowd_seed):
    return crowd_seed if plan["start_seed"] is None else plan["start_seed"]


def _seeds_by_role(plan):
    out = {"crowds": plan["crowd_seeds"],
           "crowd_roles": {str(s): role_of(s, "undocumented") for s in plan["crowd_seeds"]},
           "evaluation_starts": {str(s): _start_seed(plan, s) for s in plan["crowd_seeds"]},
           "practice_starts": {str(s): _start_seed(plan, s) for s in plan["crowd_seeds"]},
           "streams": "numpy default_rng([role tag, seed, family or round]); tags "
                      "evaluation=2, practice=3, tuning=1"}
    from .bottle_tune import TUNING_RECORD
    out["tuning"] = TUNING_RECORD
    return out


def evaluate_crowd(task, env, seed, plan, out, show=False, log=print):
    """Everything for one crowd; returns its JSON record."""
    t0 = time.time()
    params = plan["params"]["crowdskill"]
    with progress.bar(total=N_DEMOS, desc=f"crowd {seed}", unit="demo") as bar:
        demos = crowd_demonstrations(env, N_DEMOS, seed=seed, progress=bar.update)
    fails = sum(d.outcome != "success" for d in demos)
    params = {**params, "cell_size": cell_size(task.space, demos, params)}
    # the shown crowd's library stays behind as a file, for the commands that open one
    kept = _fresh_file(out / f"crowd-{seed}.sqlite") if show else None
    lib = build_library(task.space, task.controls, demos, params, path=kept)
    log(f"crowd {seed}: {N_DEMOS} demonstrations, {fails} failed; cell size "
        f"{params['cell_size']:.4f}; library {lib.n_cells} cells")
    s_seed = _start_seed(plan, seed)
    fam_starts = {name: starts_for("evaluation", s_seed, plan["starts"], f, k)
                  for k, (name, f) in enumerate(START_FAMILIES.items())}
    ctrl = make_controller(lib, task.goal, params, seed=seed)
    rec = {"seed": seed, "demos": N_DEMOS, "demo_failures": fails,
           "demo_successes_by_mentor": _by_mentor(demos), "cells": lib.n_cells,
           "cell_size": params["cell_size"],
           "start_seed": s_seed, "starts": plan["starts"], "start_families": []}
    episodes = {}
    for name, starts in fam_starts.items():
        near, gaps = nearest_demo(task.space, demos, [env.to_frame(s) for s in starts],
                                  params["cell_size"])
        with progress.bar(total=len(starts), desc=f"crowdskill, {name}", unit="ep") as bar:
            res, eps = evaluate(task, {"crowdskill": ctrl}, starts, bar=bar, env=env, keep=True)
        r = res["crowdskill"]
        episodes[name] = eps["crowdskill"]
        rec["start_families"].append({
            "name": name, "starts": len(starts), "successes": r.successes,
            "solved": r.solved, "modes": r.modes, "fallback_reasons": r.fallback_reasons,
            "terminal_reasons": r.terminal_reasons,
            "time_to_solve_s": r.time_to_solve_s,
            "nearest_demo_cells_min": float(near.min()),
            "nearest_demo_cells_median": float(np.median(near)),
            "nearest_demo_cells": [round(float(v), 3) for v in near],
            "nearest_demo_gaps_median": dict(zip(_feature_names(task.space),
                                                 np.round(np.median(gaps, 0), 3).tolist()))})
        log(f"  crowdskill, {name} starts: {r.successes}/{len(starts)} (nearest demonstration "
            f"state {near.min():.2f}-{np.median(near):.2f} cell sizes, min-median; ended "
            + ", ".join(f"{k} {v}" for k, v in r.terminal_reasons.items()) + ")")
    main = rec["start_families"][0]
    wins = [d for d in demos if d.outcome == "success"]
    rec["nearest_success_cells"] = float(nearest_demo(
        task.space, wins, [env.to_frame(s) for s in fam_starts["beneath"]],
        params["cell_size"])[0].min()) if wins else None
    if show:  # frames of the crowd-only controller: a solve if there is one
        solved = [i for i, e in enumerate(episodes["beneath"]) if e.success]
        rec["shown_start"] = solved[0] if solved else 0
        bottle_report.render_episode(out, task, ctrl, fam_starts["beneath"][rec["shown_start"]])
    rec["graph"] = graph_report(lib, task.goal, [env.to_frame(s) for s in fam_starts["beneath"]])
    rec.update(successes=main["successes"], modes=main["modes"],
               fallback_reasons=main["fallback_reasons"],
               terminal_reasons=main["terminal_reasons"],
               time_to_solve_s=main["time_to_solve_s"],
               nearest_demo_cells=main["nearest_demo_cells"])
    st = ctrl.stats()
    rec.update(replans=st["replans"],
               resynth_p50_ms=st["resynth_p50_ms"], resynth_p99_ms=st["resynth_p99_ms"],
               control_p50_ms=st.get("control_p50_ms"), control_p99_ms=st.get("control_p99_ms"),
               control_hz=summarise(episodes["beneath"]).control_hz)
    starts = fam_starts["beneath"]
    rec["baselines"] = {}
    if plan["baselines"]:
        pols = make_baselines(task.space, task.controls, demos, lib, task.goal, ctrl,
                              plan["params"], seed=seed, which=plan["baselines"])
        with progress.bar(total=len(pols) * len(starts), desc="baselines", unit="ep") as bar:
            res = evaluate(task, pols, starts, bar=bar, env=env)
        for k, r in res.items():
            rec["baselines"][k] = {"successes": r.successes, "starts": r.starts,
                                   "modes": r.modes, "fallback_reasons": r.fallback_reasons,
                                   "terminal_reasons": r.terminal_reasons,
                                   "time_to_solve_s": r.time_to_solve_s,
                                   "control_hz": r.control_hz}
        log("  baselines: " + ", ".join(f"{k} {v['successes']}/{v['starts']}"
                                        for k, v in rec["baselines"].items()))
    if plan["sweep"] and seed in plan["crowd_seeds"][:2]:
        rec["sweep"] = _sweep(task, env, demos, params, starts, main["successes"], seed, log)
    rec["self_practice"], rec["self_practice_rounds"] = _practice(
        task, env, lib, ctrl, params, plan, seed, s_seed, starts, main["successes"], log)
    rec["cells_after_practice"] = lib.n_cells
    rec["library_file"] = str(kept) if kept else None
    rec["wall_s"] = round(time.time() - t0, 1)
    lib.close()
    return rec


def _fresh_file(path):
    """``path`` with no library there (an earlier run's is replaced)."""
    for p in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        p.unlink(missing_ok=True)
    return path


def _feature_names(space):
    from ..baselines import Features
    from .bottle_methods import RELATIVE
    lin = [n for n, p in zip(space.names, space.periodic) if not p]
    return [lin[i] if i < len(lin) else f"enc{i}" for i in Features(space, RELATIVE).keep]


def _by_mentor(demos):
    out = {}
    for d in demos:
        out[d.mentor] = out.get(d.mentor, 0) + (d.outcome == "success")
    return out


def _sweep(task, env, demos, params, starts, at_one, seed, log):
    rows = []
    for f in SWEEP_FACTORS:
        if f == 1.0:
            n = at_one
        else:
            p = {**params, "cell_size": params["cell_size"] * f}
            lib = build_library(task.space, task.controls, demos, p)
            ctrl = make_controller(lib, task.goal, p, seed=seed)
            with progress.bar(total=len(starts), desc=f"sweep x{f}", unit="ep") as bar:
                n = evaluate(task, {"c": ctrl}, starts, bar=bar, env=env)["c"].successes
        rows.append({"factor": f, "cell_size": params["cell_size"] * f, "successes": n})
        log(f"  cell size x{f}: {n}/{len(starts)}")
    return rows


VALIDATION_STARTS = 20  # practice's own validation starts: a round that lowers them goes


def _practice(task, env, lib, ctrl, params, plan, seed, s_seed, starts, first, log):
    """Rounds of self-practice: the robot's attempts from practice starts join the
    library (its failures are logged, not routed), then the evaluation starts again. A
    round that solves fewer of ``VALIDATION_STARTS`` validation starts (the practice
    stream's, apart from the rounds' own and from the evaluation's) than before it is
    withdrawn: practice cannot make the library worse on what it can see. Returns the
    evaluation curve and each round's record."""
    from .self_practice import practice_round
    curve, rounds = [first], []
    if not plan["rounds"]:
        return curve, rounds
    val = starts_for("practice", s_seed, VALIDATION_STARTS, beneath_start, 1000)
    score = evaluate(task, {"c": ctrl}, val, env=env)["c"].successes
    for r in range(plan["rounds"]):
        prac = starts_for("practice", s_seed, plan["starts"], beneath_start, r)
        with progress.bar(total=2 * len(prac) + len(val), desc=f"practice round {r + 1}",
                          unit="ep") as bar:
            eps, added = practice_round(task, lib, ctrl, prac, "bottle", bar=bar, env=env)
            new = make_controller(lib, task.goal, params, hyper=ctrl.hyper, seed=seed)
            after = evaluate(task, {"c": new}, val, bar=bar, env=env)["c"].successes
            kept = after >= score
            if kept:
                score = after
            else:
                for a in added:
                    lib.delete_demonstration(a.demo_id)
                new = make_controller(lib, task.goal, params, hyper=ctrl.hyper, seed=seed)
            ctrl = new
            curve.append(evaluate(task, {"c": ctrl}, starts, bar=bar, env=env)["c"].successes)
        rounds.append({"round": r + 1, "validation": after, "validation_kept": score,
                       "kept": kept, "attempts": len(prac),
                       "attempts_solved": sum(e.success for e in eps),
                       "cells": lib.n_cells})
        log(f"  self-practice round {r + 1}: {curve[-1]}/{len(starts)} ({lib.n_cells} cells; "
            f"validation {after}/{len(val)}, {'kept' if kept else 'withdrawn'})")
    return curve, rounds


def _headline(rec):
    """A crowd's numbers for the test ledger."""
    return {"families": {f["name"]: f["successes"] for f in rec["start_families"]},
            "starts": rec["starts"], "self_practice": rec["self_practice"],
            "sweep": [r["successes"] for r in rec.get("sweep", [])],
            "baselines": {k: v["successes"] for k, v in rec["baselines"].items()}}


def _crowd_job(seed, plan, out, show):
    """One crowd, in this process or a worker."""
    task = BottleTask(FRAME)
    return evaluate_crowd(task, task.make_env(), seed, plan, Path(out), show=show)


def _aggregate(crowds, plan):
    succ = [c["successes"] for c in crowds]
    rep = {"crowds": crowds, "plan": {k: v for k, v in plan.items() if k != "params"},
           "params": plan["params"],
           "median_successes": float(np.median(succ)) if succ else None,
           "min_successes": int(min(succ)) if succ else None,
           "sweep": [{"crowd": c["seed"], "cell_size": r["cell_size"], "factor": r["factor"],
                      "successes": r["successes"]} for c in crowds for r in c.get("sweep", [])]}
    if crowds:  # the keys of the one-crowd evaluation, from the first crowd
        c = crowds[0]
        rep.update({k: c[k] for k in ("starts", "successes", "cells", "demos", "demo_failures",
                                      "replans", "nearest_success_cells",
                                      "resynth_p50_ms", "resynth_p99_ms", "time_to_solve_s",
                                      "self_practice", "baselines", "cells_after_practice")})
        rep["resynth_hz"] = 1e3 / c["resynth_p50_ms"] if c["resynth_p50_ms"] else None
    return rep


def _resumable(js, plan, prov):
    """The crowds of an earlier run of the same plan on the same code (its commit may be
    older, when the commits between add only results or docs)."""
    if not js.exists():
        return []
    old = json.loads(js.read_text())
    op = old.get("provenance", {})
    if op.get("dirty") or not prov.same_code_as(op.get("commit"), op.get("code")):
        raise SystemExit(f"--resume: {js} was made at commit {op.get('commit')} "
                         f"(dirty={op.get('dirty')}); this is {prov.commit} (dirty={prov.dirty}) "
                         "and its code differs. Results must come from one clean code: run "
                         "without --resume.")
    same = {k: v for k, v in old.get("plan", {}).items() if k != "crowd_seeds"}
    want = {k: v for k, v in _aggregate([], plan)["plan"].items() if k != "crowd_seeds"}
    if same != want or old.get("params") != plan["params"]:
        raise SystemExit(f"--resume: {js} was made with other settings ({same})")
    return [c for c in old.get("crowds", []) if c["seed"] in plan["crowd_seeds"]]


def run(args):
    if getattr(args, "library", None):
        from .stored_eval import run_stored
        parallel.from_args(args)
        return run_stored(args, START_FAMILIES, _params(args.params))
    if getattr(args, "store", None):
        raise SystemExit("--store names the server of a --library")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if getattr(args, "ray", None) and getattr(args, "jobs", 1) > 1:
        raise SystemExit("--ray spreads the episodes; --jobs the crowds: one or the other")
    parallel.from_args(args)
    plan = _plan(args)
    prov = Provenance(seeds=_seeds_by_role(plan))
    prov.seeds["jobs"] = getattr(args, "jobs", 1)
    js = args.json or out / "eval.json"
    crowds = _resumable(js, plan, prov) if args.resume else []
    done = {c["seed"] for c in crowds}
    todo = [s for s in plan["crowd_seeds"] if s not in done]
    for s in done:
        print(f"crowd {s}: kept from {js}")
    first = plan["crowd_seeds"][0]

    def finished(rec):
        rec["commit"] = prov.commit
        crowds.append(rec)
        crowds.sort(key=lambda c: plan["crowd_seeds"].index(c["seed"]))
        write_result(js, _aggregate(crowds, plan), prov)
        ledger.record(js, "bottle", rec["seed"], _headline(rec), prov)

    failed = {}

    def attempt(seed, result):
        """One crowd's result, or its error (the other crowds go on: a long run keeps
        what it finished, and --resume redoes only the failed)."""
        try:
            finished(result())
        except Exception as e:  # noqa: BLE001 - reported below, then raised
            import traceback
            traceback.print_exc()
            failed[seed] = f"{type(e).__name__}: {e}"

    if getattr(args, "jobs", 1) > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = {pool.submit(_crowd_job, s, plan, str(out), s == first): s for s in todo}
            for f in as_completed(futs):
                attempt(futs[f], f.result)
    else:
        for s in todo:
            attempt(s, lambda s=s: _crowd_job(s, plan, str(out), s == first))
    if failed:
        raise SystemExit(f"crowds failed: {failed}; the others are in {js} (--resume "
                         "redoes only the failed ones)")
    task = BottleTask(FRAME)
    report = write_result(js, _aggregate(crowds, plan), prov)
    bottle_report.print_table(report)
    bottle_report.write(out, report, task, plan)
    print(f"wrote {js} and {out / 'report.md'}")
    return 0
