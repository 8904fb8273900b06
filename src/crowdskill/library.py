"""The knowledge library: demonstrations -> segments -> cells -> routing edges, on disk
and bounded.

``add(demo)`` validates a demonstration, cuts it into segments of ``segment_points``
points, allocates or merges the cells of the segment boundaries (:mod:`.cells`), and
archives each segment as an edge a -> b of the routing graph (a: the cell of its first
point, b: the cell of its last, which is the next segment's first). An edge keeps at
most ``max_segments_per_edge`` segments and a cell at most ``max_segments_per_cell``
outgoing ones: a new segment on a full edge or cell competes with the archived ones and
the most redundant of them is dropped (see :meth:`_evict`). Storage is then bounded by
the number of cells times the cell cap, and cells converge on a stationary crowd. Every accepted demonstration is also kept whole in
an append-only log, from which :meth:`rebuild` makes a library with other parameters.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cells import CellAllocator
from .demonstrations import Demonstration, DemonstrationError
from .goals import Region
from .index import DualGraphIndex, ExactIndex
from .routing import NoRoute, RoutingGraph
from .space import StateSpace
from .store import Store, pack_points, unpack_points

COSTS = ("duration", "effort", "success", "trust")


@dataclass
class Segment:
    """An archived piece of one demonstration: points ``t`` (n,), ``states`` (n, D),
    ``controls`` (n, C), from cell ``src`` to cell ``dst``."""
    id: int
    demo_id: int
    src: int
    dst: int
    start: int
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    outcome: str
    mentor: str
    source: str

    @property
    def duration(self):
        return float(self.t[-1] - self.t[0])


@dataclass
class AddResult:
    demo_id: int
    new_cells: int
    segments: int
    dropped: int
    duplicate: bool = False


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


class KnowledgeLibrary:
    """A bounded knowledge library, persisted in one SQLite file.

    Parameters
    ----------
    space : StateSpace
        The states' names, units and ranges.
    controls : StateSpace
        The controls' names, units and ranges (no periodic dimensions).
    cell_size : float
        Cell size t, in normalised units (1 = a dimension's whole range).
    segment_points : int
        Data points per segment.
    max_segments_per_edge : int
        K, the most segments an edge keeps.
    max_segments_per_cell : int
        The most segments leaving one cell, over all its edges (default 2 K).
    path : str or Path, optional
        The SQLite file; created if missing. Default: in memory.
    cost : {"duration", "effort", "success", "trust"} or callable
        Edge cost for routing. "duration": seconds; "effort": integral of |u|^2 dt
        (controls normalised); "success": duration, doubled for segments of failed
        demonstrations; "trust": duration divided by the mentor's trust in
        ``mentor_trust`` (default 1). A callable gets ``(segment, library)``.
    index_params : dict
        Passed to :class:`DualGraphIndex`.
    preallocated : array (n, D), optional
        The earlier method (paper ref. [23]) instead of cells from the data: these fixed
        cell centres (states, e.g. a grid or a Sobol sequence over the box), located by
        exact search; every boundary state joins its nearest cell.

    Every demonstration is kept in the raw log; a failed attempt of the robot's own
    (``source="self-practice"``) registers no cells or segments: it is logged, not routed.
    """

    def __init__(self, space, controls, cell_size=0.05, segment_points=10,
                 max_segments_per_edge=8, max_segments_per_cell=None, path=None,
                 cost="duration", mentor_trust=None, index_params=None, preallocated=None,
                 _store=None):
        if not isinstance(space, StateSpace) or not isinstance(controls, StateSpace):
            raise TypeError("space and controls must be StateSpace objects")
        if controls.periodic.any():
            raise ValueError("controls cannot be periodic")
        if int(max_segments_per_edge) < 1:
            raise ValueError("max_segments_per_edge must be >= 1")
        if not (isinstance(cost, str) and cost in COSTS) and not callable(cost):
            raise ValueError(f"cost must be one of {COSTS} or a callable")
        self.space, self.controls = space, controls
        self.cell_size = float(cell_size)
        self.segment_points = int(segment_points)
        self.max_segments_per_edge = int(max_segments_per_edge)
        self.max_segments_per_cell = int(max_segments_per_cell or 2 * max_segments_per_edge)
        if self.max_segments_per_cell < self.max_segments_per_edge:
            raise ValueError("max_segments_per_cell must be >= max_segments_per_edge")
        self.cost = cost
        self.mentor_trust = dict(mentor_trust or {})
        self.index_params = dict(index_params or {})
        self.preallocated = (None if preallocated is None
                             else np.asarray(preallocated, np.float64).reshape(-1, space.dim))
        self.path = None if path is None else str(path)
        if _store is not None:
            self._store = _store
        else:
            if self.path is not None and Path(self.path).exists() and _has_library(self.path):
                raise FileExistsError(f"{self.path}: a library exists here; use "
                                      f"KnowledgeLibrary.open()")
            self._store = Store(self.path or ":memory:", create_params=self.params())
            if self.preallocated is not None:
                with self._store.transaction() as db:
                    db.executemany("INSERT INTO cells (id, demo_id, state) VALUES (?,0,?)",
                                   [(i, x.tobytes()) for i, x in enumerate(self.preallocated)])
        self._reset_memory()
        if self.preallocated is not None:
            self._cell_states = self.preallocated.copy()
            self._cell_demo = [0] * len(self.preallocated)
            self._load_index(self.preallocated)

    # -- parameters and opening --------------------------------------------------------
    def params(self):
        return {"space": self.space.to_dict(), "controls": self.controls.to_dict(),
                "cell_size": self.cell_size, "segment_points": self.segment_points,
                "max_segments_per_edge": self.max_segments_per_edge,
                "max_segments_per_cell": self.max_segments_per_cell,
                "cost": self.cost if isinstance(self.cost, str) else "duration",
                "mentor_trust": self.mentor_trust, "index_params": self.index_params,
                "preallocated": self.preallocated is not None}

    @classmethod
    def open(cls, path, create=None):
        """Reopen the library at ``path`` (index from its snapshot plus the cells added
        since, or rebuilt from the stored cells). ``create``: parameters for a new
        library if none exists there."""
        path = str(path)
        if not Path(path).exists() or not _has_library(path):
            if create is None:
                raise FileNotFoundError(f"{path}: no crowdskill library here")
            return cls(**create, path=path)
        store = Store(path)
        p = store.get("params")
        lib = cls(StateSpace.from_dict(p["space"]), StateSpace.from_dict(p["controls"]),
                  p["cell_size"], p["segment_points"], p["max_segments_per_edge"],
                  p.get("max_segments_per_cell"), path=path, cost=p["cost"], mentor_trust=p.get("mentor_trust"),
                  index_params=p.get("index_params"), _store=store)
        if p.get("preallocated"):
            lib.preallocated = np.array(store.cells()[1]).reshape(-1, lib.space.dim)
        lib._load()
        return lib

    def _reset_memory(self):
        self._alloc = CellAllocator(self.space, self.cell_size, self.segment_points,
                                    **self.index_params)
        self._cell_states = np.zeros((0, self.space.dim))
        self._cell_demo = []
        self._segments = {}            # id -> Segment
        self._edges = {}               # (src, dst) -> [segment ids]
        self._edge_stats = {}          # (src, dst) -> [seen, successes]
        self._from_cell = {}           # src -> set of (src, dst)
        self._cell_count = {}          # src -> number of segments leaving it
        self._graph = None
        self._next_segment = 1
        self._n_demos = 0

    def _load(self):
        t0 = time.perf_counter()
        self._reset_memory()
        ids, states = self._store.cells()
        S = np.array(states).reshape(len(states), self.space.dim)
        self._cell_states = S
        self._cell_demo = [r[0] for r in self._store.db.execute(
            "SELECT demo_id FROM cells ORDER BY id")]
        if ids and ids != list(range(len(ids))):
            raise ValueError(f"{self.path}: cell ids are not contiguous")
        self._load_index(S)
        for row in self._store.segments():
            sid, demo_id, src, dst, start, dur, outcome, blob, mentor, source = row
            t, x, u = unpack_points(blob, self.space.dim, self.controls.dim)
            self._archive(Segment(sid, demo_id, src, dst, start, t, x, u, outcome, mentor,
                                  source))
            self._next_segment = max(self._next_segment, sid + 1)
        for src, dst, seen, succ in self._store.edges():
            self._edge_stats[(src, dst)] = [seen, succ]
        self._n_demos = len(self._store.demonstration_ids())
        self.load_seconds = time.perf_counter() - t0

    def _snapshot_path(self):
        return None if self.path is None else self.path + ".index.npz"

    def _load_index(self, S):
        """Index from the snapshot if it is a prefix of the stored cells, plus the newer
        cells; else rebuilt from all stored cells."""
        n = len(S)
        Z = self.space.encode(S).astype(np.float32) if n else np.zeros((0, self.space.encoded_dim), np.float32)
        if self.preallocated is not None:
            self._alloc.index = ExactIndex.preallocated(Z, self.cell_size)
            return
        snap = self._snapshot_path()
        index = None
        if snap and os.path.exists(snap):
            try:
                index = DualGraphIndex.load(snap)
                k = len(index)
                if (k > n or index.dim != self.space.encoded_dim
                        or index.cell_size != self.cell_size
                        or not np.array_equal(index.centres, Z[:k])):
                    index = None
            except ValueError:
                index = None
        if index is None:
            index = DualGraphIndex(self.space.encoded_dim, self.cell_size, capacity=max(n, 1024),
                                   **self.index_params)
        if len(index) < n:
            index.insert_batch(Z[len(index):])
        self._alloc.index = index

    def checkpoint(self):
        """Write the index snapshot (makes the next open fast)."""
        snap = self._snapshot_path()
        if snap and self.preallocated is None:
            tmp = snap + ".tmp"
            self._alloc.index.save(tmp)
            os.replace(tmp, snap)

    def close(self):
        self.checkpoint()
        self._store.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- adding demonstrations ---------------------------------------------------------
    def add(self, demo: Demonstration, idempotency_key=None) -> AddResult:
        """Validate and add one demonstration in one transaction. A rejected or failed
        demonstration changes nothing. With an ``idempotency_key`` already seen, nothing
        is added and the earlier result is returned (``duplicate=True``)."""
        if idempotency_key is not None:
            prior = self._store.find_idempotent(str(idempotency_key))
            if prior is not None:
                row = self._store.demonstration(prior)
                return AddResult(prior, row[8], 0, 0, duplicate=True)
        demo = demo.validated(self.space, self.controls)
        n_cells_before = len(self._alloc)
        try:
            return self._add(demo, idempotency_key, n_cells_before)
        except BaseException:
            # the index may hold cells the database never got: reload what was committed
            self._load()
            raise

    def _add(self, demo, idempotency_key, n_before):
        if demo.source == "self-practice" and demo.outcome == "failure":
            # logged, not routed: the robot's failed attempt only replays what the
            # library already made it do, and routing through it teaches the failure
            # (bottle, one round of 50 attempts: 25 -> 16 solved with them, 27 without)
            bounds = cells = new_ids = np.zeros(0, np.int64)
            segs = []
        else:
            bounds, cells, created = self._alloc.allocate(demo.states)
            new_ids = np.flatnonzero(created)
            segs = self._cut(demo, bounds, cells)
        db = self._store.db
        with self._store.transaction():
            cur = db.execute(
                "INSERT INTO demonstrations (mentor, task, source, outcome, n_points, "
                "duration, meta, idempotency_key, received, new_cells, data) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (demo.mentor, demo.task, demo.source, demo.outcome, len(demo),
                 demo.duration, json.dumps(demo.meta), idempotency_key, time.time(),
                 int(len(new_ids)), pack_points(demo.t, demo.states, demo.controls)))
            demo_id = cur.lastrowid
            db.executemany("INSERT INTO cells (id, demo_id, state) VALUES (?,?,?)",
                           [(int(cells[i]), demo_id,
                             np.ascontiguousarray(demo.states[bounds[i]], np.float64).tobytes())
                            for i in new_ids])
            dropped = []
            touched = set()
            for s in segs:
                s.id = self._next_segment
                self._next_segment += 1
                s.demo_id = demo_id
                key = (s.src, s.dst)
                st = self._edge_stats.setdefault(key, [0, 0])
                st[0] += 1
                st[1] += s.outcome == "success"
                touched.add(key)
                self._archive(s)
                if len(self._edges[key]) > self.max_segments_per_edge:
                    dropped.append(self._evict(s, self._edges[key]))
                elif self._cell_count[s.src] > self.max_segments_per_cell:
                    dropped.append(self._evict(s, self.segments_from(s.src)))
            kept = [s for s in segs if s.id in self._segments]
            db.executemany(
                "INSERT INTO segments (id, demo_id, src, dst, start, duration, outcome, data) "
                "VALUES (?,?,?,?,?,?,?,?)",
                [(s.id, demo_id, s.src, s.dst, s.start, s.duration, s.outcome,
                  pack_points(s.t, s.states, s.controls)) for s in kept])
            new_seg_ids = {s.id for s in segs}
            old = [sid for sid in dropped if sid not in new_seg_ids]
            db.executemany("DELETE FROM segments WHERE id=?", [(sid,) for sid in old])
            db.executemany("INSERT OR REPLACE INTO edges VALUES (?,?,?,?)",
                           [(a, b, *self._edge_stats[(a, b)]) for a, b in touched])
        self._cell_states = np.vstack([self._cell_states, demo.states[bounds[new_ids]]])
        self._cell_demo.extend([demo_id] * len(new_ids))
        self._n_demos += 1
        self._graph = None
        return AddResult(demo_id, int(len(new_ids)), len(kept), len(dropped))

    def _cut(self, demo, bounds, cells):
        segs = []
        for k in range(len(bounds) - 1):
            a, b = bounds[k], bounds[k + 1]
            segs.append(Segment(0, 0, int(cells[k]), int(cells[k + 1]), int(a),
                                demo.t[a:b + 1] - demo.t[a], demo.states[a:b + 1],
                                demo.controls[a:b + 1], demo.outcome, demo.mentor,
                                demo.source))
        # shape features for the bound's competition, in one vectorised pass
        n = bounds[1:] - bounds[:-1]
        idx = np.stack([bounds[:-1], bounds[:-1] + n // 3, bounds[:-1] + (2 * n) // 3,
                        bounds[1:]], axis=1)
        F = self.space.encode(demo.states[idx.ravel()]).reshape(len(segs), -1)
        for sg, f in zip(segs, F):
            sg._shape = f
        return segs

    def _archive(self, s):
        key = (s.src, s.dst)
        self._segments[s.id] = s
        self._cell_count[s.src] = self._cell_count.get(s.src, 0) + 1
        self._edges.setdefault(key, []).append(s.id)
        self._from_cell.setdefault(s.src, set()).add(key)

    def _evict(self, new, ids):
        """Make room among the segments ``ids`` (which include the new segment ``new``):
        the new one competes with its nearest archived segment (states resampled at 4
        points, normalised) and the lower-ranked of the two is dropped; rank: from a
        successful demonstration, then a person's rather than the robot's own practice,
        then faster, then newer. Returns the dropped id."""
        others = [i for i in ids if i != new.id]
        F = np.array([self._shape(self._segments[i]) for i in others])
        d = ((F - self._shape(new)) ** 2).sum(axis=1)
        near = self._segments[others[int(np.argmin(d))]]

        def rank(s):
            return (s.outcome == "success", s.source != "self-practice", -round(s.duration, 9), s.id)
        victim = near if rank(near) < rank(new) else new
        key = (victim.src, victim.dst)
        self._edges[key].remove(victim.id)
        del self._segments[victim.id]
        self._cell_count[victim.src] -= 1
        if not self._edges[key]:
            del self._edges[key]
            self._from_cell[victim.src].discard(key)
        return victim.id

    def _shape(self, s):
        f = getattr(s, "_shape", None)
        if f is None:
            n = len(s.t) - 1
            f = s._shape = self.space.encode(s.states[[0, n // 3, (2 * n) // 3, n]]).ravel()
        return f

    # -- queries -----------------------------------------------------------------------
    def __len__(self):
        return len(self._alloc)

    @property
    def n_cells(self):
        return len(self._alloc)

    @property
    def index(self):
        return self._alloc.index

    @property
    def cell_states(self):
        """Cell centres as states (n_cells, D), in the space's units."""
        return self._cell_states

    def locate(self, state, hint=-1):
        """``(cell, distance)`` of a state, the distance in units of the cell size t
        (above 1: farther than t from every cell, i.e. off-library)."""
        s = np.asarray(state, np.float64)
        if s.shape != (self.space.dim,):
            raise ValueError(f"state must have shape ({self.space.dim},), got {s.shape}")
        if not np.isfinite(s).all():
            raise ValueError("state contains NaN or inf")
        if len(self) == 0:
            raise NoRoute(0, "the library is empty")
        return self._alloc.locate(self.space.wrap(s), hint)

    def segment(self, sid) -> Segment:
        return self._segments[sid]

    def segment_ids(self):
        """Ids of every archived segment."""
        return list(self._segments)

    def edge_segments(self, src, dst):
        """Ids of the segments archived on the edge ``src -> dst`` (empty if none)."""
        return list(self._edges.get((src, dst), ()))

    def segments_from(self, cell):
        """Ids of the archived segments that start in ``cell``."""
        return [sid for key in self._from_cell.get(cell, ()) for sid in self._edges.get(key, ())]

    def edge_stats(self, src, dst):
        seen, succ = self._edge_stats.get((src, dst), (0, 0))
        return {"seen": seen, "successes": succ, "kept": len(self._edges.get((src, dst), ()))}

    def segment_cost(self, s):
        if callable(self.cost):
            return float(self.cost(s, self))
        if self.cost == "duration":
            return s.duration
        if self.cost == "effort":
            u = (s.controls - self.controls.low) / self.controls.span * 2 - 1
            return float(np.sum(np.sum(u[:-1] ** 2, axis=1) * np.diff(s.t)))
        if self.cost == "success":
            return s.duration * (1.0 if s.outcome == "success" else 2.0)
        return s.duration / max(self.mentor_trust.get(s.mentor, 1.0), 1e-9)

    def graph(self):
        """The routing graph (rebuilt after changes)."""
        if self._graph is None:
            ids = np.fromiter(self._segments.keys(), np.int64, len(self._segments))
            segs = [self._segments[i] for i in ids]
            self._graph = RoutingGraph(len(self), [s.src for s in segs], [s.dst for s in segs],
                                       [self.segment_cost(s) for s in segs], ids)
        return self._graph

    def target_cells(self, goal):
        """Cells a goal accepts. For a Region: the cells whose centre, or a state
        registered to them (a segment's first or last point), lies in it; for a goal
        state: its cell and every cell whose centre is within t of it."""
        if not isinstance(goal, Region):
            c, _ = self.locate(goal)
            z = self.space.encode(self.space.wrap(np.asarray(goal, np.float64)))
            d2 = ((self.index.centres - z) ** 2).sum(1)
            return np.union1d([c], np.flatnonzero(d2 <= self.cell_size ** 2))
        if not len(self):
            return np.zeros(0, int)
        hit = set(np.flatnonzero(goal.contains(self._cell_states)).tolist())
        if self._segments:
            segs = list(self._segments.values())
            first = goal.contains(np.array([s.states[0] for s in segs]))
            last = goal.contains(np.array([s.states[-1] for s in segs]))
            hit.update(s.src for s, f in zip(segs, first) if f)
            hit.update(s.dst for s, f in zip(segs, last) if f)
        return np.array(sorted(hit), int)

    def route(self, start, goal, via=()) -> Route:
        """Synthesize a route from state ``start`` to ``goal`` (a state or a
        :class:`Region`) through the ordered key states ``via``, with Dijkstra on the
        routing graph. Raises :class:`NoRoute` naming the leg that cannot be done."""
        s_cell, s_dist = self.locate(start)
        return self.route_from_cell(s_cell, goal, via, start_distance=s_dist)

    def route_from_cell(self, cell, goal, via=(), start_distance=0.0, targets=None,
                        weights=None) -> Route:
        """:meth:`route` from a cell; ``targets`` may give the goal's cells, precomputed;
        ``weights`` replaces the routing graph's arc costs (see :meth:`graph`)."""
        g = self.graph()
        stops = [np.array([self.locate(v)[0]]) for v in via] + [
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
        if not seg_ids:
            return np.zeros(0), np.zeros((0, self.space.dim)), np.zeros((0, self.controls.dim))
        ts, xs, us, t0 = [], [], [], 0.0
        for k, sid in enumerate(seg_ids):
            s = self._segments[sid]
            last = k == len(seg_ids) - 1
            sl = slice(None) if last else slice(0, -1)
            ts.append(s.t[sl] + t0)
            xs.append(s.states[sl])
            us.append(s.controls[sl])
            t0 += s.duration
        return np.concatenate(ts), np.vstack(xs), np.vstack(us)

    def stats(self):
        n_seg = len(self._segments)
        pts = sum(len(s.t) for s in self._segments.values())
        pairs = [k for k in self._edges if k[0] != k[1]]
        return {"cells": len(self), "edges": len(pairs), "self_loops": len(self._edges) - len(pairs),
                "segments": n_seg, "points": pts, "demonstrations": self._n_demos,
                "bytes": self._store.library_bytes(), "log_bytes": self._store.log_bytes(),
                "file_bytes": self._store.bytes(), "cell_size": self.cell_size,
                "segment_points": self.segment_points,
                "max_segments_per_edge": self.max_segments_per_edge,
                "index": self.index.stats()}

    # -- the raw log -------------------------------------------------------------------
    def demonstration(self, demo_id) -> Demonstration:
        row = self._store.demonstration(demo_id)
        if row is None:
            raise KeyError(f"no demonstration {demo_id}")
        _, mentor, task, source, outcome, meta, blob, deleted, new_cells, received = row
        t, x, u = unpack_points(blob, self.space.dim, self.controls.dim)
        d = Demonstration(t, x, u, mentor, task, source, outcome, meta=json.loads(meta))
        d.meta.setdefault("_id", demo_id)
        return d

    def demonstrations(self, mentor=None):
        """Summaries of the logged demonstrations (not deleted), optionally one mentor's."""
        q = ("SELECT id, mentor, task, source, outcome, n_points, duration, new_cells, received "
             "FROM demonstrations WHERE deleted=0")
        args = ()
        if mentor is not None:
            q += " AND mentor=?"
            args = (mentor,)
        cols = ["id", "mentor", "task", "source", "outcome", "n_points", "duration",
                "new_cells", "received"]
        return [dict(zip(cols, r)) for r in self._store.db.execute(q + " ORDER BY id", args)]

    def delete_demonstration(self, demo_id):
        """Withdraw a demonstration: its archived segments leave the library, its row is
        marked deleted in the log (kept, so ids stay stable). Cells stay."""
        with self._store.transaction() as db:
            n = db.execute("UPDATE demonstrations SET deleted=1 WHERE id=? AND deleted=0",
                           (demo_id,)).rowcount
            if not n:
                raise KeyError(f"no demonstration {demo_id}")
            db.execute("DELETE FROM segments WHERE demo_id=?", (demo_id,))
        for sid in [s.id for s in self._segments.values() if s.demo_id == demo_id]:
            s = self._segments.pop(sid)
            key = (s.src, s.dst)
            self._edges[key].remove(sid)
            self._cell_count[s.src] -= 1
            if not self._edges[key]:
                del self._edges[key]
                self._from_cell[s.src].discard(key)
        self._n_demos -= 1
        self._graph = None

    def rebuild(self, path=None, progress=None, order_seed=None, **changes):
        """A new library from this one's raw log, with parameters changed (e.g.
        ``cell_size=0.03``), at ``path`` (default in memory). The crowd is not asked
        again: every logged demonstration is re-added, in its original order, or shuffled
        by ``order_seed`` (cells are allocated in the order data arrive, so another order
        is another partition of the same data)."""
        p = self.params()
        kw = dict(space=self.space, controls=self.controls, cell_size=p["cell_size"],
                  segment_points=p["segment_points"],
                  max_segments_per_edge=p["max_segments_per_edge"],
                  max_segments_per_cell=p["max_segments_per_cell"], cost=self.cost,
                  mentor_trust=self.mentor_trust, index_params=p["index_params"],
                  preallocated=self.preallocated)
        unknown = set(changes) - set(kw)
        if unknown:
            raise ValueError(f"cannot change {sorted(unknown)}")
        kw.update(changes)
        new = KnowledgeLibrary(path=path, **kw)
        ids = list(self._store.demonstration_ids())
        if order_seed is not None:
            ids = [ids[i] for i in np.random.default_rng(order_seed).permutation(len(ids))]
        for demo_id in ids:
            d = self.demonstration(demo_id)
            d.meta.pop("_id", None)
            new.add(d)
            if progress:
                progress(1)
        return new


def _has_library(path):
    """Whether ``path`` holds a crowdskill library (an SQLite file with our schema)."""
    import sqlite3
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            row = db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        finally:
            db.close()
    except sqlite3.DatabaseError as e:
        if "no such table" in str(e):
            return False
        raise ValueError(f"{path}: not a crowdskill library ({e})") from e
    return row is not None
