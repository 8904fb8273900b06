"""Data-oriented cells against the earlier method's pre-allocated cells (paper ref. [23]):
a full-factorial grid or a Sobol sequence over the state box, located by exact search,
with the same library, routing and evaluation."""
from __future__ import annotations

import math

import numpy as np
from scipy.stats import qmc

from ..demonstrations import Demonstration
from ..envs.block import BlockEnv
from ..library import KnowledgeLibrary
from ..mentors.block import pd_mentor, record
from ..routing import NoRoute
from ..space import StateSpace


def grid_cells(space, per_dim):
    """Centres of a full-factorial grid with ``per_dim`` cells per dimension."""
    axes = [space.low[k] + (np.arange(per_dim) + 0.5) / per_dim * space.span[k]
            for k in range(space.dim)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, space.dim)


def sobol_cells(space, n, seed=0, fixed=()):
    """n cell centres from a scrambled Sobol sequence over the state box; the ``fixed``
    dimensions (names) sit at their range's centre (dimensions that are no feature)."""
    free = [i for i, nm in enumerate(space.names) if nm not in fixed]
    m = max(0, math.ceil(math.log2(max(n, 1))))
    pts = np.full((n, space.dim), 0.5)
    pts[:, free] = qmc.Sobol(len(free), scramble=True, seed=seed).random_base2(m)[:n]
    return space.low + pts * space.span


def sobol_spacing(space, centres, ignore=()):
    """Median distance (normalised) from a centre to its nearest other centre, the
    ``ignore`` dimensions left out: the cell size such pre-allocated cells have."""
    from scipy.spatial import cKDTree

    from ..baselines import Features
    Z = Features(space, ignore)(centres)
    d, _ = cKDTree(Z).query(Z, k=2)
    return float(np.median(d[:, 1]))


def block_crowd(n, seed=0, noise=0.4):
    """n demonstrations of the block from random starts to random targets."""
    env = BlockEnv()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a, b = rng.uniform(0.05, 0.95, 2)
        out.append(record(env, pd_mentor(b, kp=rng.uniform(3, 8), kd=rng.uniform(2, 4),
                                         noise=noise, rng=rng),
                          [a, rng.uniform(-0.3, 0.3)], 100, mentor=f"m{i % 10}",
                          seed=int(rng.integers(1 << 30))))
    return env.state_space(), env.control_space(), out


def random_walk_crowd(dim, n, points=300, seed=0):
    """n smooth random walks in [0, 1]^dim (velocity an Ornstein-Uhlenbeck process,
    reflected at the walls); the control is the acceleration."""
    rng = np.random.default_rng(seed)
    space = StateSpace([f"x{k}" for k in range(dim)], np.zeros(dim), np.ones(dim))
    controls = StateSpace([f"a{k}" for k in range(dim)], -np.ones(dim), np.ones(dim))
    dt = 0.05
    out = []
    for i in range(n):
        x = rng.uniform(0.2, 0.8, dim)
        v = rng.normal(0, 0.1, dim)
        xs, us = [], []
        for k in range(points):
            a = np.clip(-1.0 * v + 0.5 * rng.normal(size=dim), -1, 1)
            xs.append(x.copy())
            us.append(a)
            v = v + dt * a
            x = x + dt * v
            hit = (x < 0) | (x > 1)
            v[hit] *= -1
            x = np.clip(x, 0, 1)
        out.append(Demonstration(np.arange(points) * dt, np.array(xs), np.array(us),
                                 mentor=f"w{i % 10}", source="scripted"))
    return space, controls, out


def build(space, controls, demos, cell_size=None, preallocated=None, segment_points=5):
    lib = KnowledgeLibrary(space, controls, cell_size=cell_size or 0.05,
                           segment_points=segment_points, max_segments_per_edge=4,
                           preallocated=preallocated)
    for d in demos:
        lib.add(d)
    return lib


def data_library_with_budget(space, controls, demos, n_cells, segment_points=5):
    """The data-oriented library whose cell count is nearest ``n_cells`` (bisection on t)."""
    lo, hi = 1e-3, 2.0
    best = None
    for _ in range(14):
        t = math.sqrt(lo * hi)
        lib = build(space, controls, demos, cell_size=t, segment_points=segment_points)
        if best is None or abs(lib.n_cells - n_cells) < abs(best.n_cells - n_cells):
            best = lib
        if abs(lib.n_cells - n_cells) <= 0.08 * n_cells:
            break
        if lib.n_cells > n_cells:
            lo = t
        else:
            hi = t
    return best


def route_success(lib, pairs, tol):
    """Fraction of (start, goal) pairs with a route whose first and last states are
    within ``tol`` (normalised distance) of the start and the goal."""
    ok = 0
    for s, g in pairs:
        try:
            r = lib.route(s, g)
        except NoRoute:
            continue
        if len(r.states) == 0:
            continue
        e = lib.space.encode
        if (np.linalg.norm(e(r.states[0]) - e(s)) <= tol
                and np.linalg.norm(e(r.states[-1]) - e(g)) <= tol):
            ok += 1
    return ok / max(len(pairs), 1)


def occupancy(lib):
    """Fraction of cells that hold any archived segment."""
    used = {c for s in lib.segments() for c in (s.src, s.dst)}
    return len(used) / max(lib.n_cells, 1)


def held_out_pairs(held_out, gap=60, per_demo=3, seed=0):
    """Start/goal pairs along held-out demonstrations: a state and the state ``gap``
    points later (a path exists; no demonstration of the library holds it)."""
    rng = np.random.default_rng(seed)
    pairs = []
    for d in held_out:
        n = len(d) - 1
        for _ in range(per_demo):
            a = int(rng.integers(0, max(n - gap, 1)))
            pairs.append((d.states[a], d.states[min(a + gap, n)]))
    return pairs


def compare(space, controls, demos, held_out, budgets, tol=0.15, seed=0, progress=None):
    """Rows of {method, budget, cells, occupancy, route_success} for data-oriented and
    Sobol cells at each budget, on start/goal pairs from held-out demonstrations."""
    pairs = held_out_pairs(held_out, seed=seed)
    rows = []
    for n in budgets:
        data = data_library_with_budget(space, controls, demos, n)
        sob = build(space, controls, demos, cell_size=data.cell_size,
                    preallocated=sobol_cells(space, n, seed))
        for name, lib in (("data-oriented", data), ("sobol", sob)):
            rows.append({"method": name, "budget": n, "cells": lib.n_cells,
                         "occupancy": occupancy(lib),
                         "route_success": route_success(lib, pairs, tol)})
        if progress:
            progress(1)
    return rows
