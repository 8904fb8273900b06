"""``crowdskill bench control``: re-synthesis and GP latency at ~8,000 cells and in
bottle-puzzle episodes (what the slowest re-syntheses are made of, phase by phase), and
our GP against scikit-learn's GaussianProcessRegressor on the same local data. Run it
alone: latency percentiles beside other jobs measure the other jobs."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..goals import Region
from ..gp import LocalGP
from ..library import KnowledgeLibrary
from ..synthesis import SkillController, pairs
from .library_cmd import crowd_demos, spaces
from ..evaluation import Provenance, write_result


def register(sub):
    p = sub.add_parser("control", help="re-synthesis (locate + route + GP fit) and GP "
                                       "prediction latency; ours vs scikit-learn's GP")
    p.add_argument("--cells", type=int, default=8000)
    p.add_argument("--queries", type=int, default=500)
    p.add_argument("--bottle-crowd", type=int, default=100,
                   help="a tuning crowd whose library the bottle episodes use")
    p.add_argument("--bottle-episodes", type=int, default=6,
                   help="bottle episodes from tuning starts (0: skip the bottle)")
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=run)


def build(cells, log=print):
    """A 12-D library with about ``cells`` cells from the benchmark crowd."""
    space, controls = spaces(12)
    t = 0.12
    for _ in range(8):
        lib = KnowledgeLibrary(space, controls, cell_size=t, segment_points=10)
        seed = 0
        while lib.n_cells < cells and seed < 400:
            for d in crowd_demos(12, 10, 1000, 0.012, seed):
                lib.add(d)
            seed += 1
        if lib.n_cells >= 0.9 * cells or seed >= 400:
            break
        t *= 0.8
    log(f"  library: {lib.n_cells} cells, {lib.stats()['segments']} segments (t = {t:.3f})")
    return lib


def run(args):
    prov = Provenance()
    lib = build(args.cells)
    rng = np.random.default_rng(0)
    # the goal: the region around a cell's state, far from most
    g = lib.cell_states[rng.integers(lib.n_cells)]
    w = 0.1
    goal = Region(lib.space, {n: (v - w, v + w) for n, v in zip(lib.space.names[:3], g[:3])})
    ctrl = SkillController(lib, goal, replan_period=0.0)
    ctrl.cost_to_go()
    states = lib.cell_states[rng.integers(lib.n_cells, size=args.queries)]
    states = states + rng.normal(0, 0.2 * lib.cell_size, states.shape)
    # one untimed re-synthesis of each kind first: numba compiles on first use
    for x in states[:5]:
        ctrl.reset()
        ctrl.resynthesize(lib.locate(np.clip(x, 0, 1))[0], 0.0)
    ctrl.resynth_phases.clear()
    lat = []
    for x in np.clip(states, 0, 1):
        ctrl.reset()
        cell, _ = lib.locate(x)
        t0 = time.perf_counter()
        ctrl.resynthesize(cell, 0.0)
        lat.append(time.perf_counter() - t0)
    lat = np.array(lat) * 1e3
    synthetic = phase_report(ctrl.resynth_phases)
    # GP prediction with 500 local points
    ids = lib.segment_ids()
    segs = [lib.segment(ids[i]) for i in rng.choice(len(ids), 80, replace=False)]
    X, U = pairs(lib, segs, ctrl.lookahead)
    X, U = X[:500], U[:500]
    gp = LocalGP(ctrl.hyper)
    t0 = time.perf_counter()
    gp.fit(X, U)
    fit_ms = (time.perf_counter() - t0) * 1e3
    Q = X[rng.integers(len(X), size=300)] + rng.normal(0, 0.01, (300, X.shape[1]))
    pl = []
    for q in Q:
        t0 = time.perf_counter()
        gp.predict(q)
        pl.append(time.perf_counter() - t0)
    pl = np.array(pl) * 1e3
    sk = _sklearn(ctrl.hyper, X, U, Q)
    report = {"cells": lib.n_cells, "resynth_p50_ms": float(np.median(lat)),
              "resynth_p99_ms": float(np.percentile(lat, 99)),
              "gp_points": len(X), "gp_fit_ms": fit_ms,
              "gp_predict_p50_ms": float(np.median(pl)),
              "gp_predict_p99_ms": float(np.percentile(pl, 99)), "sklearn": sk,
              "modes": synthetic["modes"], "mode_latency": synthetic["mode_latency"],
              "p99_made_of": synthetic["p99_made_of"]}
    print(f"re-synthesis at {lib.n_cells} cells: p50 {report['resynth_p50_ms']:.2f} ms, "
          f"p99 {report['resynth_p99_ms']:.2f} ms")
    _print_phases(synthetic)
    if args.bottle_episodes:
        report["bottle"] = bottle(args.bottle_crowd, args.bottle_episodes)
        b = report["bottle"]
        print(f"bottle (crowd {b['crowd']}, {b['cells']} cells, {b['episodes']} episodes, "
              f"{b['resyntheses']} re-syntheses): p50 {b['resynth_p50_ms']:.2f} ms, "
              f"p99 {b['resynth_p99_ms']:.2f} ms")
        _print_phases(b)
    print(f"GP with {len(X)} points: fit {fit_ms:.2f} ms, predict p50 "
          f"{report['gp_predict_p50_ms'] * 1e3:.0f} us, p99 {report['gp_predict_p99_ms'] * 1e3:.0f} us")
    print(f"scikit-learn GaussianProcessRegressor, same kernel and data: fit "
          f"{sk['fit_ms']:.2f} ms, predict p99 {sk['predict_p99_ms'] * 1e3:.0f} us "
          f"(max |difference| of means {sk['max_abs_diff']:.2e})")
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    return 0


def phase_report(phases):
    """Re-synthesis latency by mode, and the mean of each phase over the calls at or
    above the 99th percentile. ``phases``: a controller's ``resynth_phases``."""
    from ..synthesis import SkillController
    names = SkillController.PHASES
    modes = np.array([p[0] for p in phases])
    ph = np.array([p[1:] for p in phases], float) * 1e3
    tot = ph.sum(axis=1)
    out = {"resyntheses": len(tot), "resynth_p50_ms": float(np.median(tot)),
           "resynth_p99_ms": float(np.percentile(tot, 99)), "modes": {},
           "mode_latency": {}}
    for m in sorted(set(modes.tolist())):
        sel = tot[modes == m]
        out["modes"][m] = int(len(sel))
        out["mode_latency"][m] = {"count": int(len(sel)), "p50_ms": float(np.median(sel)),
                                  "p99_ms": float(np.percentile(sel, 99))}
    slow = tot >= np.percentile(tot, 99)
    order = np.argsort(-tot)[:10]
    out["p99_made_of"] = {
        "calls": int(slow.sum()),
        "modes": {str(m): int(c) for m, c in zip(*np.unique(modes[slow], return_counts=True))},
        "mean_ms": {n: float(v) for n, v in zip(names, ph[slow].mean(axis=0))},
        "median_ms": {n: float(v) for n, v in zip(names, np.median(ph[slow], axis=0))},
        "slowest": [{"mode": str(modes[i]), **{n: float(v) for n, v in zip(names, ph[i])}}
                    for i in order]}
    return out


def _print_phases(rep):
    for m, r in rep["mode_latency"].items():
        print(f"  {m:<9} {r['count']:>6} calls: p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms")
    s = rep["p99_made_of"]
    parts = ", ".join(f"{k} {v:.2f}" for k, v in s["median_ms"].items())
    print(f"  the slowest 1 % ({s['calls']} calls, modes {s['modes']}): median ms {parts}")


def bottle(crowd, episodes, log=print):
    """Re-synthesis in bottle-puzzle episodes: a tuning crowd's library and controller
    (the evaluation's parameters), episodes from that crowd's tuning starts."""
    from ..envs.bottle import BottleTask
    from ..evaluation import evaluate, starts_for
    from ..evaluation.seeds import role_of
    from ..jobs import bottle_methods as bm
    from ..mentors.bottle import beneath_start
    if role_of(crowd) != "tuning":
        raise SystemExit(f"--bottle-crowd {crowd} is a test crowd: latency is measured on "
                         f"tuning crowds")
    task = BottleTask(bm.FRAME)
    env = task.make_env()
    lib, ctrl = bm.crowd_controller(task, env, crowd)
    starts = starts_for("tuning", crowd, episodes, beneath_start, 11)
    log(f"  bottle: {lib.n_cells} cells, {episodes} episodes")
    members = getattr(ctrl, "members_", [ctrl])
    evaluate(task, {"crowdskill": ctrl}, starts[:1], seed=0, env=env)  # compiles; untimed
    for m in members:
        m.resynth_phases.clear()
    evaluate(task, {"crowdskill": ctrl}, starts, seed=0, env=env)
    rep = phase_report([p for m in members for p in m.resynth_phases])
    st = ctrl.stats()
    rep.update(crowd=crowd, cells=lib.n_cells, episodes=episodes, members=len(members),
               control_p50_ms=st.get("control_p50_ms"), control_p99_ms=st.get("control_p99_ms"))
    return rep


def _sklearn(h, X, U, Q):
    """scikit-learn's GP with our fitted kernel, hyperparameters frozen (constant mean:
    the comparison is of the factorisation and prediction, ours without its linear mean)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel
    Y = (U - U.mean(0)) / (U.std(0) + 1e-9)
    kern = ConstantKernel(h.signal_var, "fixed") * RBF(h.length_scales, "fixed")
    m = GaussianProcessRegressor(kern, alpha=h.noise_var, optimizer=None)
    t0 = time.perf_counter()
    m.fit(X, Y)
    fit = (time.perf_counter() - t0) * 1e3
    pl = []
    for q in Q:
        t0 = time.perf_counter()
        m.predict(q[None], return_std=True)
        pl.append(time.perf_counter() - t0)
    ours = LocalGP(h, ridge=None).fit(X, U)
    diff = max(float(np.abs(ours.predict(q, False) - (m.predict(q[None])[0] * (U.std(0) + 1e-9)
                                                      + U.mean(0))).max()) for q in Q[:50])
    return {"fit_ms": fit, "predict_p50_ms": float(np.median(pl) * 1e3),
            "predict_p99_ms": float(np.percentile(pl, 99) * 1e3), "max_abs_diff": diff}
