"""Routing over a library: goal regions to cells, Dijkstra over the archived segments
(:class:`~crowdskill.routing.RoutingGraph`), and the stitched plan (:class:`Route`).

Edge cost is a segment's duration (seconds): routes prefer the fastest archived motion,
the paper's choice. A segment whose end the world drew (a jump in the data) is priced at
its expected cost by whoever routes to a goal (:class:`~crowdskill.synthesis.recovery.
Reachability`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..goals import Region
from ..routing import NoRoute, RoutingGraph
from .outcomes import find_jumps, jump_outcomes


@dataclass
class Route:
    """A synthesized skill plan. ``cells`` visited in order, the archived ``segments``
    between them (ids), the stitched sequence ``t`` (s, from 0), ``states``,
    ``controls``, and its total ``cost``. ``legs[i]`` is the slice of ``cells`` for leg
    i (start -> key state 1 -> ... -> goal)."""
    cells: list
    segments: list
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    cost: float
    legs: list = field(default_factory=list)
    start_distance: float = 0.0

    @property
    def duration(self):
        return float(self.t[-1]) if len(self.t) else 0.0

    def to_dict(self):
        return {"cells": self.cells, "segments": self.segments, "cost": self.cost,
                "duration": self.duration, "start_distance": self.start_distance,
                "legs": self.legs, "t": self.t.tolist(), "states": self.states.tolist(),
                "controls": self.controls.tolist()}


class Router:
    """Routes over one library, through its public queries (cells, segments, locate).
    The routing graph and the segments' points are cached until :meth:`invalidate`."""

    def __init__(self, library):
        self.lib = library
        self._graph = None
        self._points = None
        self._draws = self._after_draw = self._ids = self._durations = None

    def invalidate(self):
        self._graph = None
        self._points = None

    def _segment_points(self):
        """Every archived segment's states stacked (M, D), the row each segment starts
        and ends at, and its first and last cells; None without segments. Cached, with
        the segments' ids and durations the graph is built from: every new goal scans
        them all (a goal change is milliseconds, a rebuild is not)."""
        if self._points is None:
            ids = np.asarray(self.lib.segment_ids(), np.int64)
            segs = [self.lib.segment(i) for i in ids]
            if not segs:
                return None
            ends = np.cumsum([len(s.states) for s in segs])
            self._points = (np.vstack([s.states for s in segs]),
                            np.concatenate([[0], ends[:-1]]), ends,
                            np.array([s.src for s in segs], np.int64),
                            np.array([s.dst for s in segs], np.int64))
            self._ids, self._durations = ids, np.array([s.duration for s in segs])
            X, starts = self._points[:2]
            jumps = find_jumps(self.lib.space, X, starts, ends)
            self._draws = jump_outcomes(self.lib.space, X, jumps, self._points[4])
            # the rows a segment reaches only by a draw: its first cell does not lead there
            rows, seg, _ = jumps
            drawn = np.isin(seg, np.fromiter(self._draws, np.int64, len(self._draws)))
            after = np.zeros(len(X) + 1, np.int64)
            np.add.at(after, rows[drawn] + 1, 1)
            np.add.at(after, ends[seg[drawn]], -1)
            self._after_draw = np.cumsum(after[:-1]) > 0
        return self._points

    def graph(self):
        """The routing graph; a segment whose jump is a draw is a drawn arc
        (:func:`~.outcomes.jump_outcomes`)."""
        if self._graph is None:
            points = self._segment_points()
            if points is None:
                self._graph = RoutingGraph(self.lib.n_cells, [], [], [], [])
            else:
                ids = self._ids
                self._graph = RoutingGraph(
                    self.lib.n_cells, points[3], points[4], self._durations, ids,
                    outcomes={int(ids[k]): c for k, c in self._draws.items()})
        return self._graph

    def target_cells(self, goal):
        """Cells a goal accepts. For a Region: the cells whose centre lies within t of
        its box, the cells a segment ending in it ends in, and the first cells of
        segments that pass through it (a region smaller than a cell may hold no centre
        and no archived segment's end; a segment whose jump is a draw passes through
        only what it reaches before its jump: where a draw lands is not where its first
        cell leads); for a goal state: its cell and every cell whose centre is within t
        of it."""
        lib = self.lib
        if not isinstance(goal, Region):
            c, _ = lib.locate(goal)
            z = lib.space.encode(lib.space.wrap(np.asarray(goal, np.float64)))
            d2 = ((lib.index.centres - z) ** 2).sum(1)
            return np.union1d([c], np.flatnonzero(d2 <= lib.cell_size ** 2))
        if not lib.n_cells:
            return np.zeros(0, int)
        hit = set(np.flatnonzero(goal.contains(lib.cell_states)).tolist())
        if goal.bounds:
            hit.update(np.flatnonzero(goal.distance(lib.cell_states) <= lib.cell_size).tolist())
        points = self._segment_points()
        if points is not None:
            X, starts, ends, src, dst = points
            inside = goal.contains(X)
            passes = np.add.reduceat(inside & ~self._after_draw, starts) > 0
            hit.update(src[passes].tolist())
            hit.update(dst[inside[ends - 1]].tolist())
        return np.array(sorted(hit), int)

    def route_from_cell(self, cell, goal, via=(), start_distance=0.0, targets=None,
                        weights=None) -> Route:
        """The cheapest route from ``cell`` through the key states ``via`` to ``goal``;
        ``targets``: the goal's cells, precomputed; ``weights``: arc costs replacing the
        graph's. Raises :class:`NoRoute` naming the leg that cannot be done."""
        g = self.graph()
        stops = [np.array([self.lib.locate(v)[0]]) for v in via] + [
            self.target_cells(goal) if targets is None else np.asarray(targets)]
        cells, arcs, cost, legs = [int(cell)], [], 0.0, []
        for leg, targets in enumerate(stops):
            if len(targets) == 0:
                raise NoRoute(leg, f"leg {leg}: no cell of the library lies in the goal "
                                   f"{goal!r}")
            if cells[-1] in set(targets.tolist()):
                legs.append([len(cells) - 1, len(cells) - 1])
                continue
            found = g.shortest([cells[-1]], targets, weights)
            if found is None:
                what = "the goal" if leg == len(stops) - 1 else f"key state {leg + 1}"
                raise NoRoute(leg, f"leg {leg}: no archived segments lead from cell "
                                   f"{cells[-1]} to {what}")
            c, a, co = found
            legs.append([len(cells) - 1, len(cells) - 1 + len(a)])
            cells.extend(c[1:])
            arcs.extend(a)
            cost += co
        seg_ids = [int(g.segment[a]) for a in arcs]
        t, x, u = self.stitch(seg_ids)
        return Route(cells, seg_ids, t, x, u, cost, legs, float(start_distance))

    def stitch(self, seg_ids):
        """The state/control sequence of consecutive segments, re-timed from 0."""
        lib = self.lib
        if not seg_ids:
            return np.zeros(0), np.zeros((0, lib.space.dim)), np.zeros((0, lib.controls.dim))
        ts, xs, us, t0 = [], [], [], 0.0
        for k, sid in enumerate(seg_ids):
            s = lib.segment(sid)
            last = k == len(seg_ids) - 1
            sl = slice(None) if last else slice(0, -1)
            ts.append(s.t[sl] + t0)
            xs.append(s.states[sl])
            us.append(s.controls[sl])
            t0 += s.duration
        return np.concatenate(ts), np.vstack(xs), np.vstack(us)
