"""The bottle puzzle end to end (paper §5): a failing crowd's demonstrations -> a
library -> autonomous solving with online re-synthesis from starts with the ball beneath
the tool, which no demonstration begins from; baselines; self-practice; a report.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import progress
from ..baselines import BehaviourCloning, KNNRegression
from ..envs.bottle import BottlePuzzleEnv, goal_region
from ..library import KnowledgeLibrary
from ..mentors.bottle import beneath_start, crowd_demonstrations
from ..synthesis import SkillController
from .discretization import sobol_cells

CELL_SIZE = 0.0525  # chosen on two other crowds (see docs/design.md): results swing with it
SEGMENT_POINTS = 5
LOOKAHEAD = 5
MIN_STEP = 0.01  # targets only from archived points that move (mentors pause a lot)
HORIZON = 12     # edges ahead whose segments train the GP: enough points for its linear part
STALL = 1.0      # s without progress before the route's first arc is made dearer
FRAME = "tool"  # states seen from the tool: the puzzle is symmetric about the bottle's axis
SOBOL_CELLS = 1 << 15  # the earlier method's budget that still fits this machine's time


def register_eval(sub):
    p = sub.add_parser("bottle", help="autonomous bottle-puzzle solving from ball-beneath-tool "
                                      "starts, with baselines and self-practice")
    _args(p)
    p.set_defaults(func=run)


def _args(p):
    p.add_argument("--starts", type=int, default=None, help="evaluation starts (default 10; --full 50)")
    p.add_argument("--full", action="store_true", help="the 50-start evaluation")
    p.add_argument("--rounds", type=int, default=None, help="self-practice rounds (default 1; --full 3)")
    p.add_argument("--out", default="crowdskill-data/bottle", help="library, report and figures")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-baselines", action="store_true")


def make_controller(lib, goal, replan_period=0.0, hyper=None, seed=0, **kw):
    """The bottle's controller. No last step in the GP's input: the tool's state has no
    velocities, but the mentors' last step follows from their control rather than
    causing it, and a GP that leans on it keeps a hovering tool hovering (from 20
    ball-beneath starts: 13 solved against 6 with it). No global prior: fitted on all the
    data it averages the failing mentors' motions in (9 against 13 of 20). Targets only
    from archived points that move, five points on: from 50 ball-beneath starts, 25
    solved against 14 with any point three on (and 25 against 13 from 50 others). See
    docs/design.md for the measurements."""
    opts = dict(lookahead=LOOKAHEAD, horizon=HORIZON, history=False, global_prior=False,
                relative=("tool_rz",) if FRAME == "tool" else (), min_step=MIN_STEP,
                stall_seconds=STALL)
    opts.update(kw)
    return SkillController(lib, goal, replan_period=replan_period, hyper=hyper, seed=seed,
                           **opts)


def starts_far_from_successes(lib, demos, starts):
    """Distance (in cell sizes) from each start to the nearest state of any successful
    demonstration: the starts are new if all exceed 1."""
    S = np.vstack([d.states for d in demos if d.outcome == "success"]) if any(
        d.outcome == "success" for d in demos) else np.zeros((0, lib.space.dim))
    if not len(S):
        return np.full(len(starts), np.inf)
    Z = lib.space.encode(S)
    return np.array([np.sqrt(((Z - lib.space.encode(s)) ** 2).sum(1).min()) / lib.cell_size
                     for s in starts])


def episode(env, policy, start, reset=None, record=False):
    env.reset(options={"state": start})
    if reset:
        reset()
    frames, states, controls, spent = [], [], [], 0.0
    term = False
    for k in range(env.max_steps):
        s = env.observe()
        states.append(s)
        t0 = time.perf_counter()
        u = np.clip(policy(s, k * env.dt), env.controls.low, env.controls.high)
        spent += time.perf_counter() - t0
        controls.append(u)
        if record and k % 10 == 0:
            frames.append(env.render())
        _, _, term, trunc, _ = env.step(u)
        if term or trunc:
            break
    return {"success": bool(term), "seconds": (k + 1) * env.dt, "steps": k + 1,
            "policy_seconds": spent, "states": np.array(states),
            "controls": np.array(controls), "frames": frames}


def run(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n_starts = args.starts or (50 if args.full else 10)
    rounds = args.rounds if args.rounds is not None else (3 if args.full else 1)
    env = BottlePuzzleEnv(render_mode="rgb_array", width=320, height=320, frame=FRAME)
    t0 = time.time()
    with progress.bar(total=50, desc="crowd demonstrations", unit="demo") as bar:
        demos = crowd_demonstrations(env, 50, seed=args.seed, progress=bar.update)
    fails = sum(d.outcome != "success" for d in demos)
    print(f"crowd: 50 demonstrations from 10 mentors, {fails} failed ({time.time() - t0:.0f} s)")
    path = out / "library.sqlite"
    for p in (path, Path(str(path) + "-wal"), Path(str(path) + "-shm"), Path(str(path) + ".index.npz")):
        if p.exists():
            p.unlink()
    lib = KnowledgeLibrary(env.space, env.controls, cell_size=CELL_SIZE,
                           segment_points=SEGMENT_POINTS, path=path)
    for d in demos:
        lib.add(d)
    lib.checkpoint()
    print(f"library: {lib.n_cells} cells, {lib.stats()['segments']} segments -> {path}")
    rng = np.random.default_rng(1000 + args.seed)
    starts = [beneath_start(rng) for _ in range(n_starts)]
    far = starts_far_from_successes(lib, demos, [env.to_frame(s) for s in starts])
    print(f"starts: {n_starts} with the ball beneath the tool; nearest successful-demonstration "
          f"state at {far.min():.1f} cell sizes or more")
    goal = goal_region(FRAME)
    ctrl = make_controller(lib, goal, seed=args.seed)
    policies = {"crowdskill": (ctrl, ctrl.reset)}
    if not args.no_baselines:
        succ = [d for d in demos if d.outcome == "success"]
        bc = BehaviourCloning(env.space, env.controls, seed=args.seed).fit(demos)
        knn = KNNRegression(env.space, env.controls).fit(demos)
        ol = make_controller(lib, goal, replan_period=None, hyper=ctrl.hyper)
        sob_lib = KnowledgeLibrary(env.space, env.controls, cell_size=CELL_SIZE,
                                   segment_points=SEGMENT_POINTS,
                                   preallocated=sobol_cells(env.space, SOBOL_CELLS, args.seed))
        for d in demos:
            sob_lib.add(d)
        sob = make_controller(sob_lib, goal, hyper=ctrl.hyper)
        policies.update({"bc": (bc, None), "bc_success_only": (
            BehaviourCloning(env.space, env.controls, seed=args.seed).fit(succ), None),
            "knn": (knn, None), "open_loop": (ol, ol.reset), "sobol": (sob, sob.reset)})
    results, best = {}, None
    with progress.bar(total=n_starts * len(policies), desc="episodes", unit="ep") as bar:
        for name, (pol, reset) in policies.items():
            eps = []
            for s in starts:
                eps.append(episode(env, pol, s, reset))
                bar.update(1)
            ok = [e for e in eps if e["success"]]
            results[name] = {"successes": len(ok), "starts": len(eps),
                             "time_to_solve_s": float(np.mean([e["seconds"] for e in ok])) if ok else None,
                             "control_hz": float(sum(e["steps"] for e in eps)
                                                 / max(sum(e["policy_seconds"] for e in eps), 1e-9))}
            if name == "crowdskill":
                best = next((s for s, e in zip(starts, eps) if e["success"]),
                            starts[int(np.argmax([e["states"][:, 8].max() for e in eps]))])
    st = ctrl.stats()
    crowd_cells = lib.n_cells
    shown = episode(env, ctrl, best, ctrl.reset, record=True)  # the crowd-only controller
    resynth_hz = 1e3 / st["resynth_p50_ms"] if st["resynth_p50_ms"] else None
    curve = [results["crowdskill"]["successes"]]
    for r in range(rounds):
        # the robot's own attempts, successes and failures alike, join the library
        prng = np.random.default_rng(5000 + r)
        attempts = [episode(env, ctrl, s, ctrl.reset)
                    for s in [beneath_start(prng) for _ in range(n_starts)]]
        for e in attempts:
            lib.add(_as_demo(e, env))
        ctrl = make_controller(lib, goal, hyper=ctrl.hyper)
        curve.append(sum(episode(env, ctrl, s, ctrl.reset)["success"] for s in starts))
        print(f"self-practice round {r + 1}: {curve[-1]}/{n_starts} ({lib.n_cells} cells)")
    report = {"starts": n_starts, "successes": results["crowdskill"]["successes"],
              "cells": crowd_cells, "cells_after_practice": lib.n_cells, "demos": 50,
              "demo_failures": fails,
              "resynth_hz": resynth_hz, "resynth_p50_ms": st["resynth_p50_ms"],
              "resynth_p99_ms": st["resynth_p99_ms"], "replans": st["replans"],
              "time_to_solve_s": results["crowdskill"]["time_to_solve_s"],
              "nearest_success_cells": float(far.min()),
              "self_practice": curve, "baselines": {k: v for k, v in results.items() if k != "crowdskill"}}
    print(f"\n  {'method':<16} {'successes':>10} {'time to solve':>14} {'control Hz':>11}")
    for k, v in results.items():
        tts = f"{v['time_to_solve_s']:.1f} s" if v["time_to_solve_s"] else "-"
        print(f"  {k:<16} {v['successes']:>6}/{n_starts:<3} {tts:>14} {v['control_hz']:>11.0f}")
    print(f"  re-synthesis: p50 {st['resynth_p50_ms']:.2f} ms, p99 {st['resynth_p99_ms']:.2f} ms "
          f"({resynth_hz:.0f} Hz at p50)")
    _write_report(out, report, shown, curve)
    js = args.json or out / "eval.json"
    js.parent.mkdir(parents=True, exist_ok=True)
    js.write_text(json.dumps(report, indent=1))
    print(f"wrote {js} and {out / 'report.md'}")
    lib.close()
    return 0


def _as_demo(ep, env):
    """A self-practice attempt as a demonstration of the robot's own."""
    from ..demonstrations import Demonstration
    X = np.clip(env.space.wrap(ep["states"]), env.space.low, env.space.high)
    return Demonstration(np.arange(len(X)) * env.dt, X, ep["controls"], mentor="robot",
                         task="bottle", source="self-practice",
                         outcome="success" if ep["success"] else "failure")


def _seconds(s):
    return "-" if s is None else f"{s:.1f} s"


def _write_report(out, report, ep, curve):
    from ..plots import _plt
    import imageio.v2 as imageio
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(range(len(curve)), [c / report["starts"] for c in curve], marker="o")
    ax.set_xlabel("self-practice rounds")
    ax.set_ylabel("success rate (ball beneath tool)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)
    frames = ep["frames"]
    if frames:
        idx = np.linspace(0, len(frames) - 1, 6).round().astype(int)
        strip = np.concatenate([frames[i] for i in idx], axis=1)
        imageio.imwrite(out / "frames.png", strip)
        imageio.mimsave(out / "episode.gif", frames[::2], duration=0.2)
    lines = ["# Bottle puzzle: autonomous solving", "",
             f"Crowd: {report['demos']} demonstrations, {report['demo_failures']} failed. "
             f"Library: {report['cells']} cells.", "",
             "| method | successes | time to solve |", "|---|---|---|",
             f"| crowdskill (re-synthesis every control period) | {report['successes']}/{report['starts']} | "
             f"{_seconds(report['time_to_solve_s'])} |"]
    for k, v in report["baselines"].items():
        lines.append(f"| {k} | {v['successes']}/{report['starts']} | {_seconds(v['time_to_solve_s'])} |")
    lines += ["", f"Re-synthesis: p50 {report['resynth_p50_ms']:.2f} ms, p99 "
              f"{report['resynth_p99_ms']:.2f} ms.", "",
              f"Self-practice (successes per round): {curve}", "",
              "![success](success.png)", "",
              f"Episode ({'solved' if ep['success'] else 'not solved: the best attempt'}):", "",
              "![frames](frames.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
