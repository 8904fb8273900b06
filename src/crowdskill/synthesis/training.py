"""Which data train the controller's local GP, and as what.

A training row is ``[x, target - x] -> u``: the normalised state of an archived point
(the ``relative`` columns zeroed), the change to the point ``lookahead`` on in its own
segment, and the control the mentor applied. The GP learns from the segments the route
chose, not from all data near the state: mentors' controls for one (state, change)
differ with what they meant to do (docs/design.md, "Control").
"""
from __future__ import annotations

import numpy as np

from ..gp import GPHyperparameters


def relative_mask(space, names):
    """Encoded columns of the ``relative`` state dimensions (non-periodic ones)."""
    mask = np.zeros(space.encoded_dim, bool)
    lin = [n for n, p in zip(space.names, space.periodic) if not p]
    for n in names:
        if n not in lin:
            raise ValueError(f"relative dimension {n!r} is not a non-periodic state name")
        mask[lin.index(n)] = True
    return mask


def _n_rows(n):
    """Rows a segment of n points gives (n may be an array): every point but the last
    (its one point if n = 1)."""
    return np.maximum(n - 1, 1)


def pairs(lib, segments, lookahead, rel=None):
    """GP inputs ``[x, target - x]`` (n, 2E), normalised, the ``rel`` columns of x zeroed,
    and outputs u (n, C) from the points of ``segments``, segment after segment; the
    target of point i is point i + ``lookahead`` of the same segment (its last point for
    the last ones). One encoding of all the segments' states, no per-segment loop."""
    if not segments:
        return np.zeros((0, 2 * lib.space.encoded_dim)), np.zeros((0, lib.controls.dim))
    lens = np.array([len(s.states) for s in segments])
    first = np.concatenate([[0], np.cumsum(lens)[:-1]])
    Z = lib.space.encode(np.concatenate([s.states for s in segments]))
    C = np.concatenate([s.controls for s in segments])
    nrows = _n_rows(lens)
    seg = np.repeat(np.arange(len(segments)), nrows)
    local = np.arange(nrows.sum()) - np.repeat(np.cumsum(nrows) - nrows, nrows)
    i = first[seg] + local
    j = first[seg] + np.minimum(local + lookahead, lens[seg] - 1)
    here = Z[i]
    if rel is not None and rel.any():
        here[:, rel] = 0.0
    return np.hstack([here, Z[j] - Z[i]]), C[i]


def transitions(lib, segments, rel=None):
    """The forward model's rows from the points of ``segments``: normalised states Z
    (n, E) and next states (n, E), the ``rel`` columns zeroed in both, and the controls
    V (n, C) in units of the controls' range; one row per consecutive pair of points of
    a segment."""
    E, C = lib.space.encoded_dim, lib.controls.dim
    if not segments:
        return np.zeros((0, E)), np.zeros((0, C)), np.zeros((0, E))
    lens = np.array([len(s.states) for s in segments])
    Z = lib.space.encode(np.concatenate([s.states for s in segments]))
    if rel is not None and rel.any():
        Z[:, rel] = 0.0
    V = np.concatenate([s.controls for s in segments]) / lib.controls.span
    last = np.cumsum(lens) - 1
    i = np.setdiff1d(np.arange(len(Z)), last)
    return Z[i], V[i], Z[i + 1]


class TrainingRows:
    """:func:`pairs` of segments, each segment's rows computed once (re-synthesis refits
    on mostly the same segments every control period); the segments not seen before
    are computed in one batch."""

    def __init__(self, lib, lookahead, rel):
        self.lib, self.lookahead, self.rel = lib, int(lookahead), rel
        self._rows = {}

    def __call__(self, segments):
        if not segments:
            return pairs(self.lib, [], self.lookahead, self.rel)
        keys = [(s.id, s.demo_id, s.start) for s in segments]
        new = {k: s for k, s in zip(keys, segments) if k not in self._rows}
        if new:
            X, U = pairs(self.lib, list(new.values()), self.lookahead, self.rel)
            ends = np.cumsum(_n_rows(np.array([len(s.states) for s in new.values()])))[:-1]
            for k, x, u in zip(new, np.split(X, ends), np.split(U, ends)):
                self._rows[k] = (x, u)
        rows = [self._rows[k] for k in keys]
        return np.vstack([r[0] for r in rows]), np.vstack([r[1] for r in rows])


def nearest_rows(X, U, z, rel, max_points):
    """At most ``max_points`` rows, those whose state is nearest to ``z`` (E,)."""
    if len(X) <= max_points:
        return X, U
    zc = np.where(rel, 0.0, z)
    keep = np.argsort(((X[:, :len(zc)] - zc) ** 2).sum(1))[:max_points]
    return X[keep], U[keep]


def fit_hyperparameters(lib, lookahead, rel=None, n_sample=400, seed=0):
    """GP hyperparameters fitted on the rows of up to 300 randomly chosen segments."""
    ids = lib.segment_ids()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(ids), min(len(ids), 300), replace=False)
    X, U = pairs(lib, [lib.segment(ids[i]) for i in pick], lookahead, rel)
    return GPHyperparameters.fit(X, U, n_sample=n_sample, seed=seed)


def route_segments(lib, route, cell, horizon):
    """The segments that train the GP along ``route`` from ``cell``: every segment archived
    on the route's first ``horizon`` edges, after the dwelling in ``cell`` (its self-loops)
    of the mentors who took the route's way out: without it the plan runs ahead of what
    they did here."""
    segs = []
    for sid in route.segments[:horizon]:
        s = lib.segment(sid)
        segs.extend(lib.segment(k) for k in lib.edge_segments(s.src, s.dst))
    if route.segments:
        first = lib.segment(route.segments[0])
        who = {lib.segment(k).demo_id for k in lib.edge_segments(first.src, first.dst)}
        segs = [lib.segment(k) for k in lib.edge_segments(cell, cell)
                if lib.segment(k).demo_id in who] + segs
    return segs


def hold_segments(lib, cell, goal, targets, state=None):
    """At the goal: the segments from goal cell ``cell`` and its dual-graph neighbours that
    end in the goal (the mentors' motions that keep it); all of those segments if none
    does, or if ``state`` (raw) lies outside the goal region: the motions that keep the
    goal rest, and those that enter it move. ``cell`` is the goal cell the controller
    plans from (within t of the state; not necessarily its nearest cell)."""
    from ..goals import Region
    near = [cell] + lib.index.neighbours(cell).tolist()
    out = []
    for c in near:
        out.extend(lib.segment(s) for s in lib.segments_from(c))
    if isinstance(goal, Region) and state is not None and not goal.contains(state)[0]:
        return out
    if isinstance(goal, Region):
        ends = goal.contains(np.array([s.states[-1] for s in out])) if out else []
        stay = [s for s, e in zip(out, ends) if e and s.src in targets]
    else:
        stay = [s for s in out if s.dst in targets and s.src in targets]
    return stay or out


def model_input(z, target, rel):
    """The GP's input for state ``z`` and ``target`` (both normalised, (E,))."""
    return np.concatenate([np.where(rel, 0.0, z), target - z])


class NearbyTransitions:
    """The forward model's data: the archived transitions nearest a state, from every
    segment of the library (the dynamics do not depend on where a route goes, unlike the
    controls the GP learns). Stacked and indexed (a k-d tree) once per version of the
    library's routing graph."""

    def __init__(self, lib, rel):
        self.lib, self.rel = lib, rel
        self._graph = None

    def __call__(self, z, n):
        """The ``n`` transitions (Z, V, Z_next) whose state is nearest normalised ``z``."""
        g = self.lib.graph()
        if g is not self._graph:
            from scipy.spatial import cKDTree
            self._graph = g
            segs = [self.lib.segment(i) for i in self.lib.segment_ids()]
            self._rows = transitions(self.lib, segs, self.rel)
            self._tree = cKDTree(self._rows[0]) if len(self._rows[0]) else None
        if self._tree is None:
            return self._rows
        zq = np.where(self.rel, 0.0, z)
        _, i = self._tree.query(zq, k=min(int(n), len(self._rows[0])))
        i = np.atleast_1d(i)
        return tuple(a[i] for a in self._rows)
