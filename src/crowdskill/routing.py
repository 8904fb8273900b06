"""The routing graph (cells as nodes, archived segments as edges) and Dijkstra's
algorithm on its flat CSR arrays, with multi-target search for goal regions, and the
arc costs that price an arc whose end the world draws at its expected cost."""
from __future__ import annotations

import warnings

import numpy as np
from numba import njit


class NoRoute(Exception):
    """No route exists; ``leg`` is the index of the unreachable leg (0 = start to the
    first key state or goal)."""

    def __init__(self, leg, message):
        self.leg = leg
        super().__init__(message)


@njit(cache=True)
def _heap_push(hk, hv, n, key, val):
    i = n
    hk[i] = key
    hv[i] = val
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= hk[i]:
            break
        hk[p], hk[i] = hk[i], hk[p]
        hv[p], hv[i] = hv[i], hv[p]
        i = p
    return n + 1


@njit(cache=True)
def _heap_pop(hk, hv, n):
    key, val = hk[0], hv[0]
    n -= 1
    hk[0] = hk[n]
    hv[0] = hv[n]
    i = 0
    while True:
        l = 2 * i + 1
        if l >= n:
            break
        c = l
        if l + 1 < n and hk[l + 1] < hk[l]:
            c = l + 1
        if hk[i] <= hk[c]:
            break
        hk[c], hk[i] = hk[i], hk[c]
        hv[c], hv[i] = hv[i], hv[c]
        i = c
    return key, val, n


@njit(cache=True)
def dijkstra(indptr, indices, weights, sources, is_target, dist, pred):
    """Shortest paths from any of ``sources`` until the first target is settled.

    ``dist``/``pred`` (n,) are scratch arrays filled here. Returns the target reached,
    or -1. Edge weights must be non-negative.
    """
    n = indptr.shape[0] - 1
    dist[:] = np.inf
    pred[:] = -1
    cap = indices.shape[0] + sources.shape[0] + 1
    hk = np.empty(cap, np.float64)
    hv = np.empty(cap, np.int64)
    h = 0
    for s in sources:
        if 0 <= s < n:
            dist[s] = 0.0
            h = _heap_push(hk, hv, h, 0.0, s)
    while h > 0:
        d, u, h = _heap_pop(hk, hv, h)
        if d > dist[u]:
            continue
        if is_target[u]:
            return u
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = d + weights[e]
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                h = _heap_push(hk, hv, h, nd, v)
    return -1


class RoutingGraph:
    """Directed graph over cells with one weighted arc per (a, b) pair: the cheapest
    archived segment from a to b. Self-loops are left out (they go nowhere).

    ``outcomes``: ``{segment id: cells (n,)}`` of the segments whose end is drawn (a
    jump, :mod:`crowdskill.library.outcomes`): the cells taking it was seen to lead to.
    An arc whose segment is one of them is *drawn* (``drawn``, ``drawn_outcomes``); a
    pair of cells with a segment that is not drawn keeps that one."""

    def __init__(self, n_cells, src, dst, cost, seg, outcomes=None):
        src = np.asarray(src, np.int64)
        dst = np.asarray(dst, np.int64)
        cost = np.asarray(cost, np.float64)
        seg = np.asarray(seg, np.int64)
        keep = src != dst
        src, dst, cost, seg = src[keep], dst[keep], cost[keep], seg[keep]
        if (cost < 0).any():
            raise ValueError("edge costs must be non-negative")
        # cheapest segment per (src, dst), one the world does not draw before one it does
        outcomes = outcomes or {}
        drawn = np.isin(seg, np.fromiter(outcomes, np.int64, len(outcomes)))
        order = np.lexsort((cost, drawn, dst, src))
        src, dst, cost, seg, drawn = (a[order] for a in (src, dst, cost, seg, drawn))
        first = np.ones(len(src), bool)
        first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
        self.src, self.dst = src[first], dst[first]
        self.weights, self.segment = cost[first], seg[first]
        self.n = int(n_cells)
        self.indptr = np.zeros(self.n + 1, np.int64)
        np.add.at(self.indptr, self.src + 1, 1)
        np.cumsum(self.indptr, out=self.indptr)
        self.indices = self.dst.astype(np.int64)
        self._dist = np.empty(self.n)
        self._pred = np.empty(self.n, np.int64)
        self.drawn = np.flatnonzero(drawn[first])
        self.drawn_outcomes = [np.asarray(outcomes[int(sid)], np.int64)
                               for sid in self.segment[self.drawn]]

    @property
    def n_edges(self):
        return len(self.indices)

    def shortest(self, sources, targets, weights=None):
        """Cheapest path from any source cell to any target cell: ``(cells, arcs, cost)``
        where arcs index this graph's arcs (``self.segment[arcs]`` are the segments).
        ``weights`` (n_edges,) replaces the arcs' costs for this search."""
        is_target = np.zeros(self.n, np.bool_)
        t = np.asarray(targets, np.int64)
        is_target[t[(t >= 0) & (t < self.n)]] = True
        s = np.asarray(sources, np.int64)
        w = self.weights if weights is None else np.asarray(weights, np.float64)
        hit = dijkstra(self.indptr, self.indices, w, s, is_target,
                       self._dist, self._pred)
        if hit < 0:
            return None
        cells = [int(hit)]
        while self._pred[cells[-1]] >= 0:
            cells.append(int(self._pred[cells[-1]]))
        cells.reverse()
        arcs = [self.arc(a, b) for a, b in zip(cells[:-1], cells[1:])]
        return cells, arcs, float(self._dist[hit])

    def cost_to_go(self, targets, weights=None):
        """(n,) the cheapest path's cost from every cell to any of ``targets`` (inf
        where none leads there): Dijkstra on the reversed graph. ``weights`` (n_edges,)
        replaces the arcs' costs."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra as sp_dijkstra
        t = np.asarray(targets, np.int64)
        if not len(t):
            return np.full(self.n, np.inf)
        w = self.weights if weights is None else np.asarray(weights, np.float64)
        keep = np.isfinite(w)   # an arc priced at inf is no arc
        # scipy drops explicit zeros: a free arc keeps a trace of cost
        A = csr_matrix((w[keep] + 1e-12, (self.dst[keep], self.src[keep])),
                       shape=(self.n, self.n))
        return sp_dijkstra(A, directed=True, indices=t, min_only=True)

    def expected_weights(self, targets, rounds=100):
        """Arc costs that price every drawn arc at no less than its expected cost: its
        own cost plus how much more its outcomes' mean cost to go is than that of the
        cell it is archived to (never less than its own; inf when an outcome leads
        nowhere near the targets). A drawn arc archived to one of its better outcomes is
        priced at its expectation exactly, one archived to a worse outcome above it (its
        cost is never lowered), so the cheapest path takes a draw at its expected cost
        or not at all. Found by repeating :meth:`cost_to_go` until the costs hold (value
        iteration from below), at most ``rounds`` times (a warning says when they did
        not). None when no arc is drawn: the costs are the arcs' own."""
        if not len(self.drawn):
            return None
        w = self.weights.copy()
        own, to = self.weights[self.drawn], self.dst[self.drawn]
        for _ in range(int(rounds)):
            V = self.cost_to_go(targets, w)
            mean = np.array([V[o].mean() for o in self.drawn_outcomes])
            with np.errstate(invalid="ignore"):   # inf - inf: the arc leads nowhere
                extra = np.where(np.isfinite(mean), np.maximum(mean - V[to], 0.0), np.inf)
            new, old = own + extra, w[self.drawn]
            w[self.drawn] = new
            # equal infinities are close: an arc that leads nowhere stays so
            if np.allclose(old, new, rtol=1e-9, atol=1e-9):
                return w
        warnings.warn(f"expected_weights: the costs still moved after {rounds} rounds "
                      "(draws that mostly lead back): the drawn arcs are priced low")
        return w

    def arc(self, a, b):
        """Index of the arc from cell a to cell b (KeyError when there is none)."""
        lo, hi = self.indptr[a], self.indptr[a + 1]
        hit = np.flatnonzero(self.indices[lo:hi] == b)
        if not len(hit):
            raise KeyError((a, b))
        return int(lo + hit[0])
