"""``crowdskill bench index``: our dual graph against hnswlib, faiss, cKDTree and brute
force on the same sequential cell-allocation stream, in one process, one thread each.

For each method it records stream throughput, wrong decisions against the exact rule
(replayed exactly, see :mod:`.verify`), cold locate recall and latency on held-out
states within t of a cell, distance evaluations per operation and memory growth.
"""
from __future__ import annotations

import ctypes
import gc
import json
import math
import time
from pathlib import Path

import numpy as np
import psutil

from . import competitors as cp
from .streams import crowd_trajectories, uniform
from .verify import exact_nearest, score_decisions

POINTS_PER_TRAJ = 200
POINTS_PER_CELL = 5.0      # stream length, in points per final cell
STEP = 1.0 / 3.0           # consecutive points of a trajectory, in units of t
CHECK_ALL_UP_TO = 1_000_000  # decisions checked exactly one by one; above, a sample
CHECK_SAMPLE = 200_000


def make_stream(kind, dim, cells, seed=0, cell_size=None, log=print):
    """The stream as a list of float32 (n_i, dim) arrays, the cell size t chosen so that
    allocating it ends near ``cells`` cells, held-out states (2000, dim) and held-out
    trajectories (for hinted locates; None for uniform data)."""
    n_points = int(cells * POINTS_PER_CELL)
    if kind == "uniform":
        def gen(t):
            # in chunks, for progress and the throughput curve (no chunk is hinted)
            pts = uniform(dim, n_points, seed)
            return [pts[i:i + POINTS_PER_TRAJ] for i in range(0, n_points, POINTS_PER_TRAJ)]
        held = uniform(dim, 2000, seed + 1000)
        held_trajs = None
        # half the cube within t of a cell at the end: n * V_D(t) ~ ln 2
        vol = math.pi ** (dim / 2) / math.gamma(dim / 2 + 1)
        t0 = (math.log(2) / (cells * vol)) ** (1 / dim)
    else:
        n_traj = max(1, n_points // POINTS_PER_TRAJ)

        def gen(t):
            return crowd_trajectories(dim, n_traj, POINTS_PER_TRAJ, STEP * t, seed=seed)
        t0 = 0.1 * (1e4 / cells) ** (1 / max(dim - 1, 1))
        held = None
    if cell_size is None:
        t = _calibrate(gen, dim, cells, t0, log)
    else:
        t = float(cell_size)
    trajs = gen(t)
    if held is None:
        h = crowd_trajectories(dim, 200, POINTS_PER_TRAJ, STEP * t, seed=seed + 1000)
        held = np.concatenate(h)[::10][:2000]
        held_trajs = h[:50]
    return trajs, t, np.ascontiguousarray(held, np.float32), held_trajs


def _count_cells(trajs, dim, t):
    r, _ = make_runner("dualgraph", dim, t, 1 << 12)
    r.stream(trajs)
    return r.n


def _calibrate(gen, dim, cells, t, log):
    """Secant search on log t for the cell size that ends near ``cells`` cells. Before
    a bracket exists each step assumes cells ~ t^-k with k from the last two passes
    (2 at first: trajectory cells grow like t^-2..3 whatever the dimension; a guess of
    D/2 moved t by 3 % a pass in 24-D), clamped to [0.5, D/2]; overshooting only makes
    the bracket sooner."""
    lo = hi = prev = None
    for it in range(12):
        n = _count_cells(gen(t), dim, t)
        log(f"  calibrating t: t={t:.5g} -> {n} cells (target {cells})")
        if abs(n - cells) <= 0.05 * cells:
            return t
        if n > cells:
            lo = (t, n)
        else:
            hi = (t, n)
        if lo and hi:
            # cells ~ t^-k locally: interpolate in log-log
            k = math.log(lo[1] / hi[1]) / math.log(hi[0] / lo[0])
            t = lo[0] * (lo[1] / cells) ** (1 / max(k, 0.1))
            if not lo[0] < t < hi[0]:
                t = math.sqrt(lo[0] * hi[0])
        else:
            k = 2.0
            if prev is not None and prev[1] and n and prev[1] != n and prev[0] != t:
                k = math.log(prev[1] / n) / math.log(t / prev[0])
            k = min(max(k, 0.5), max(dim / 2, 1))
            prev = (t, n)
            t = t * (n / cells) ** (1 / k) if n else t / 2
    return t


def _rss_mb():
    return psutil.Process().memory_info().rss / 2 ** 20


def _release_memory():
    """Collect garbage and hand freed heap back to the OS, so that the next runner's
    resident-memory growth is its own."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def make_runner(method, dim, t, capacity, hnsw_m=16, hnsw_ef=50):
    """(runner, uses_hint) for a method name."""
    if method == "dualgraph":
        return cp.DualGraphRunner(dim, t, capacity), True
    if method == "dualgraph-nohint":
        return cp.DualGraphRunner(dim, t, capacity, name=method), False
    if method == "hnswlib":
        return cp.HnswlibRunner(dim, t, capacity, hnsw_m, hnsw_ef), True
    if method == "faiss":
        return cp.FaissRunner(dim, t, capacity, hnsw_m, hnsw_ef), True
    if method == "usearch":
        return cp.UsearchRunner(dim, t, capacity, hnsw_m, hnsw_ef), True
    if method == "ckdtree":
        return cp.CKDTreeRunner(dim, t, capacity), True
    if method == "brute":
        return cp.BruteRunner(dim, t, capacity), True
    raise ValueError(f"unknown method {method!r}")


def run_one(method, trajs, held, held_trajs, t, dim, kind, capacity, progress=None,
            check_sample=CHECK_SAMPLE):
    """Stream ``trajs`` through a fresh runner of ``method`` and score it."""
    _release_memory()
    rss0 = peak = _rss_mb()
    runner, hint = make_runner(method, dim, t, capacity)
    # uniform points are independent: the previous point's cell says nothing about the
    # next one's, so no method is hinted (chaining them made the dual graph trust a
    # local search started at a random cell)
    hint = hint and kind != "uniform"
    ids, created, curve, pts_curve, ev_curve = [], [], [], [], []
    index = runner.index if isinstance(runner, cp.DualGraphRunner) else None
    last_ins = last_ev = 0
    next_mark = 1000
    pts = 0
    t_start = time.perf_counter()
    for k, tr in enumerate(trajs):
        i, c = runner.stream([tr], hint=hint)
        ids.append(i)
        created.append(c)
        pts += len(tr)
        if progress:
            progress(len(tr))
        if index is not None and runner.n >= next_mark:
            s = index.stats()
            ins, ev = s["inserts"], s["dist_evals_per_insert"] * s["inserts"]
            if ins > last_ins:
                ev_curve.append((runner.n, (ev - last_ev) / (ins - last_ins)))
            last_ins, last_ev = ins, ev
            next_mark = runner.n * 1.25
        curve.append((runner.n, time.perf_counter() - t_start))
        pts_curve.append(pts)
        if k % 64 == 0:
            peak = max(peak, _rss_mb())
    elapsed = time.perf_counter() - t_start
    mem = max(peak, _rss_mb()) - rss0
    Q = np.concatenate(trajs)
    ids = np.concatenate(ids)
    created = np.concatenate(created)
    C = np.array(runner.C[:runner.n])
    checked = len(Q) if len(Q) <= CHECK_ALL_UP_TO else check_sample
    fn, fm = score_decisions(C, Q, ids, created, t, sample=checked)
    wrong = fn + fm
    j_ex, d_ex = exact_nearest(C, held)
    near = d_ex <= t
    got, lat = cp.time_locates(runner, held[near])
    recall = float(np.mean(got == j_ex[near])) if near.any() else float("nan")
    hinted = {}
    if held_trajs is not None:
        got_h, lat_h = cp.time_hinted_locates(runner, held_trajs)
        H = np.concatenate(held_trajs)
        jh, dh = exact_nearest(C, H)
        nh = dh <= t
        hinted = {"locate_hint_queries": int(nh.sum())}
        if nh.any():
            hinted.update(locate_hint_recall=float(np.mean(got_h[nh] == jh[nh])),
                          locate_hint_p50_us=float(np.median(lat_h[nh]) * 1e6),
                          locate_hint_p99_us=float(np.percentile(lat_h[nh], 99) * 1e6))
    n_cells = int(runner.n)
    # adds are timed on held-out states farther than t from every cell: points that
    # really make a cell, in every library
    far = held[~near] if held_trajs is None else np.concatenate([held[~near], H[~nh]])
    calls = _library_calls(runner, held[near], far)
    return {
        "method": runner.name, "data": kind, "dim": dim, "cells": n_cells,
        "points": int(len(Q)), "cell_size": t,
        "points_per_s": len(Q) / elapsed, "seconds": elapsed,
        "false_new": int(fn), "false_merge": int(fm), "decisions_checked": int(checked),
        "wrong_rate": wrong / checked, "wrong_rate_ci95": _wilson(wrong, checked),
        "locate_recall": recall, "locate_queries": int(near.sum()),
        "locate_p50_us": float(np.median(lat) * 1e6) if near.any() else None,
        "locate_p99_us": float(np.percentile(lat, 99) * 1e6) if near.any() else None,
        **hinted,
        **calls,
        "dist_evals_per_op": runner.dist_evals_per_op(),
        "peak_mem_mb": mem,
        "curve": _thin(curve),
        "points_curve": _thin(pts_curve),
        "insert_evals_curve": ev_curve,
    }


def _wilson(k, n, z=1.96):
    """95 % Wilson interval of a rate k / n."""
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, c - h), min(1.0, c + h)]


def _library_calls(runner, near, far, n=1000, seed=0):
    """p50 of each library's own single k = 1 query (``query_us``, on held-out states
    within t of a cell) and single-point add (``insert_us``, on held-out states farther
    than t from every cell, in random order; None for indexes that do not grow a point
    at a time), each timed around the call alone. Runs last: the adds change the index."""
    out = {"query_us": None, "insert_us": None,
           "insert_points": int(min(n, len(far)))}
    if len(near):
        lat = cp.time_calls(lambda q, i: runner.query_call(q), near[:n])
        out["query_us"] = float(np.median(lat) * 1e6)
    Q = far[np.random.default_rng(seed).permutation(len(far))[:n]]
    if not len(Q):
        return out
    try:
        start = runner.n
        runner.resize(len(runner.C) + len(Q))
        out["insert_us"] = float(np.median(cp.time_calls(runner.insert_call, Q, start)) * 1e6)
    except NotImplementedError:
        pass
    return out


def _thin(curve, n=40):
    if len(curve) <= n:
        return curve
    idx = np.unique(np.geomspace(1, len(curve), n).astype(int) - 1)
    return [curve[i] for i in idx]
