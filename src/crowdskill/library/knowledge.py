"""The knowledge library: demonstrations -> segments -> cells -> routing edges, on disk
and bounded.

``add(demo)`` is one pass: validate, allocate or merge the cells of the segment
boundaries (:mod:`crowdskill.cells`), cut the segments, let the archive admit them
(:mod:`.archive`, under the :mod:`.policy`), and commit everything in one transaction
(:mod:`.store`). Every accepted demonstration is also kept whole in an append-only log,
from which :meth:`~KnowledgeLibrary.rebuild` makes a library with other parameters.
Routes are planned by :class:`.router.Router`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..demonstrations import Demonstration, validated_all
from ..space import StateSpace
from .archive import cut_segments
from .policy import SELF_PRACTICE, CrowdPolicy
from .router import Router
from .store import open_store, redact, store_exists
from .stored import StoredLibrary


_SIZES = ("cell_size", "segment_points", "max_segments_per_edge", "max_segments_per_cell")
ALLOCATIONS = ("cover", "arrival")


@dataclass
class AddResult:
    demo_id: int
    new_cells: int
    segments: int
    dropped: int
    duplicate: bool = False


def _whole(name, value, least, most=2 ** 31 - 1):
    """``value`` as an int from ``least`` to ``most`` (the kernels' 32-bit counts), or a
    ValueError that names ``name`` (a library's definition may come from a request:
    1e400 is a JSON number)."""
    try:
        n = int(value)
    except (TypeError, ValueError, OverflowError):
        n = None
    if n is None or n != value or not least <= n <= most:
        raise ValueError(f"{name} must be a whole number from {least} to {most}, "
                         f"not {value!r}")
    return n


def _checked_sizes(space, controls, cell_size, segment_points, per_edge, per_cell):
    """The library's sizes, validated: ``(cell_size, segment_points, per_edge, per_cell)``
    (``per_cell`` None: 2 ``per_edge``), or the error that names the one at fault."""
    if not isinstance(space, StateSpace) or not isinstance(controls, StateSpace):
        raise TypeError("space and controls must be StateSpace objects")
    if controls.periodic.any():
        raise ValueError("controls cannot be periodic")
    if not (np.isfinite(float(cell_size)) and float(cell_size) > 0):
        raise ValueError(f"cell_size must be a positive number, not {cell_size!r}")
    points = _whole("segment_points", segment_points, 2)
    per_edge = _whole("max_segments_per_edge", per_edge, 1)
    per_cell = _whole("max_segments_per_cell", per_cell or 2 * per_edge, 1)
    if per_cell < per_edge:
        raise ValueError("max_segments_per_cell must be >= max_segments_per_edge")
    return float(cell_size), points, per_edge, per_cell


def _rebuild_order(store, order_seed):
    """The live demonstrations' ids in the log's order (not by id), or with
    ``order_seed`` the crowd's shuffled and the robot's practice after them in its own."""
    live = set(store.demonstration_ids())
    ids = [d for _, kind, d, _ in store.log_entries() if kind == "add" and d in live]
    if order_seed is None:
        return ids
    robot = {d for d in ids if store.demonstration(d)[3] == SELF_PRACTICE}
    crowd = [d for d in ids if d not in robot]
    shuffled = [crowd[i] for i in np.random.default_rng(order_seed).permutation(len(crowd))]
    return shuffled + [d for d in ids if d in robot]


class KnowledgeLibrary(StoredLibrary):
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
    index_params : dict
        Passed to :class:`~crowdskill.index.DualGraphIndex`.
    preallocated : array (n, D), optional
        The earlier method (paper ref. [23]) instead of cells from the data: these fixed
        cell centres (states, e.g. a grid or a Sobol sequence over the box), located by
        exact search; every boundary state joins its nearest cell.
    policy : optional
        Which demonstrations are routed and which segments a full edge keeps
        (:class:`~.policy.CrowdPolicy` by default: the robot's failed practice is logged,
        not routed).
    allocation : "arrival" or "cover"
        The order in which segment boundaries are offered to the cells. "arrival": as
        the demonstrations arrive (the paper's; what a library that grows online, as a
        service's, does). "cover": :meth:`add_many` (and so :meth:`rebuild`) offers a
        batch's boundaries densest first
        (:meth:`~crowdskill.cells.CellAllocator.allocate_many`), so the same
        demonstrations in any order give the same library (the bottle's and the Gym
        tasks' libraries); :meth:`add` has only its own arrival to go by, and a rebuild
        covers everything again. Libraries made before this option open as "arrival".
    """

    def __init__(self, space, controls, cell_size=0.05, segment_points=10,
                 max_segments_per_edge=8, max_segments_per_cell=None, path=None,
                 index_params=None, preallocated=None, policy=None, allocation="arrival",
                 _store=None):
        self.space, self.controls = space, controls
        self.cell_size, self.segment_points, self.max_segments_per_edge, \
            self.max_segments_per_cell = _checked_sizes(space, controls, cell_size,
                                                        segment_points, max_segments_per_edge,
                                                        max_segments_per_cell)
        self.index_params = dict(index_params or {})
        self.preallocated = (None if preallocated is None
                             else np.asarray(preallocated, np.float64).reshape(-1, space.dim))
        self.policy = policy or CrowdPolicy()
        if allocation not in ALLOCATIONS:
            raise ValueError(f"allocation must be one of {ALLOCATIONS}, not {allocation!r}")
        self.allocation = allocation
        self.path = None if path is None else str(path)
        self._router = Router(self)
        if _store is None:
            self._create()
        else:  # KnowledgeLibrary.open
            self._store = _store

    # -- parameters and opening --------------------------------------------------------
    def _sizes(self):
        return {k: getattr(self, k) for k in _SIZES}

    def params(self):
        """What the file stores about this library: the constructor's parameters (spaces
        as dicts, and whether the cells were pre-allocated)."""
        return {"space": self.space.to_dict(), "controls": self.controls.to_dict(),
                **self._sizes(), "index_params": self.index_params,
                "preallocated": self.preallocated is not None, "allocation": self.allocation}

    def _create(self):
        if self.path is not None and store_exists(self.path):
            raise FileExistsError(f"{self._store_name()}: a library exists here; use "
                                  f"KnowledgeLibrary.open()")
        self._store = open_store(self.path or ":memory:", create_params=self.params())
        if self.preallocated is not None:
            with self._store.transaction():
                self._store.insert_cells(range(len(self.preallocated)), 0, self.preallocated)
        self._load()

    @classmethod
    def open(cls, path, create=None, wait=False):
        """Reopen the library at ``path`` (index from its snapshot plus the cells added
        since, or rebuilt from the stored cells). ``create``: parameters for a new
        library if none exists there. ``wait``: wait for the writer lock instead of
        raising :class:`~.store.LibraryLocked`."""
        path = str(path)
        if not store_exists(path):
            if create is None:
                raise FileNotFoundError(f"{redact(path)}: no crowdskill library here")
            return cls(**create, path=path)
        return cls._from_store(open_store(path, wait=wait), path)

    @classmethod
    def from_snapshot(cls, data):
        """A read-only library in memory from a published snapshot's bytes
        (:mod:`.snapshot`): routes, locate and stats, as the builder had it."""
        from .snapshot import SnapshotStore
        return cls._from_store(SnapshotStore(data), None)

    @classmethod
    def from_params(cls, p, **kw):
        """A new library with the parameters :meth:`params` wrote (``p``), and ``kw``
        (``path=...``)."""
        return cls(StateSpace.from_dict(p["space"]), StateSpace.from_dict(p["controls"]),
                   **{k: p.get(k) for k in _SIZES}, index_params=p.get("index_params"),
                   allocation=p.get("allocation", "arrival"), **kw)

    @classmethod
    def _from_store(cls, store, path):
        try:
            p = store.get("params")
            if p.get("cost", "duration") != "duration":
                raise ValueError(f"{redact(path)}: made with edge cost {p['cost']!r}, which "
                                 "this version no longer offers (routes cost duration)")
            lib = cls.from_params(p, path=path, _store=store)
            if p.get("preallocated"):
                lib.preallocated = np.array(store.cells()[1]).reshape(-1, lib.space.dim)
            lib._load()
        except BaseException:  # a library that cannot be opened is not left locked
            store.close()
            raise
        return lib

    # -- adding demonstrations ---------------------------------------------------------
    def add(self, demo: Demonstration, idempotency_key=None) -> AddResult:
        """Validate and add one demonstration in one transaction. A rejected or failed
        demonstration changes nothing. With an ``idempotency_key`` already seen, nothing
        is added and the earlier result is returned (``duplicate=True``), if the earlier
        upload was this one; another under the same key raises
        :class:`~.store.IdempotencyConflict`."""
        demo = demo.validated(self.space, self.controls)
        if idempotency_key is not None:
            prior = self._store.find_idempotent(str(idempotency_key), demo)
            if prior is not None:
                row = self._store.demonstration(prior)
                return AddResult(prior, row[8], 0, 0, duplicate=True)
        try:
            with self._store.transaction():
                return self._add(demo, idempotency_key)
        except BaseException:
            # the index may hold cells the database never got: reload what was committed
            self._load()
            raise

    def add_many(self, demos, progress=None, chunk=256):
        """Add many demonstrations (a dataset): every one is validated before any is
        added (a malformed one raises, naming its index and field, and nothing changes),
        then they are added in order, ``chunk`` per transaction (with allocation
        "cover": all in one, their cells allocated together first). Returns the
        :class:`AddResult` of each."""
        checked = validated_all(demos, self.space, self.controls)
        plans = [None] * len(checked)
        if self.allocation == "cover" and self.preallocated is None:
            # the cells of a batch are allocated together, in an order of their own, and
            # their ids in that order: one transaction keeps the stored ids contiguous
            chunk = max(len(checked), 1)
            routed = [i for i, d in enumerate(checked) if self.policy.routes(d)]
            try:
                alloc = self._alloc.allocate_many([checked[i].states for i in routed])
            except BaseException:
                self._load()
                raise
            for i, a in zip(routed, alloc):
                plans[i] = a
        out = []
        for k in range(0, len(checked), chunk):
            part = list(zip(checked[k:k + chunk], plans[k:k + chunk]))
            try:
                with self._store.transaction():
                    out.extend(self._add(d, None, plan) for d, plan in part)
            except BaseException:
                self._load()
                raise
            if progress:
                progress(len(part))
        return out

    def _add(self, demo, idempotency_key, plan=None):
        """One demonstration's pass, inside the caller's transaction: logged and applied
        at once (the embedded library)."""
        r = self._apply_add(demo, idempotency_key=idempotency_key, plan=plan)
        self._store.set_next_segment(self._archive.next_id)
        return r

    def _apply_add(self, demo, logged_id=None, idempotency_key=None, plan=None):
        """Cells, segments and edges of one demonstration: logged here and applied at
        once (``logged_id`` None, the embedded library), or the entry ``logged_id`` an
        ingest process logged (the builder). ``plan``: its cells, allocated with a
        batch's (:meth:`~crowdskill.cells.CellAllocator.allocate_many`); a cover's
        single demonstration is a batch of one, so that a replay of the log gives it."""
        bounds, new_cells, rows, segs = self._cut(demo, plan)
        st = self._store
        if logged_id is None:
            demo_id = st.insert_demonstration(demo, idempotency_key, len(new_cells))
            st.append_log("add", demo_id, applied=True)
        else:
            demo_id = logged_id
            st.set_new_cells(demo_id, len(new_cells))
        new_states = demo.states[bounds[rows]]
        st.insert_cells(new_cells, demo_id, new_states)
        kept, dropped, touched = self._archive.admit(segs, demo_id)
        st.insert_segments(demo_id, kept)
        new_seg_ids = {s.id for s in segs}
        st.delete_segments([sid for sid in dropped if sid not in new_seg_ids])
        st.put_edges(self._archive.edge_counters(touched))
        if len(new_cells):  # at their ids: a batch's cells are not made demonstration by one
            n = int(new_cells.max()) + 1
            if n > len(self._cell_states):
                pad = np.full((n - len(self._cell_states), self.space.dim), np.nan)
                self._cell_states = np.vstack([self._cell_states, pad])
            self._cell_states[new_cells] = new_states
        self._n_demos += 1
        self._router.invalidate()
        return AddResult(demo_id, int(len(new_cells)), len(kept), len(dropped))

    def _cut(self, demo, plan):
        """``(bounds, new cell ids, their rows in bounds, segments)`` of one demonstration:
        from its batch's ``plan``, else allocated now; nothing for one only logged."""
        if not self.policy.routes(demo):
            empty = np.zeros(0, np.int64)
            return empty, empty, empty, []
        if plan is None and self.allocation == "cover" and self.preallocated is None:
            plan = self._alloc.allocate_many([demo.states])[0]
        if plan is not None:
            bounds, cells, new_cells, rows = plan
        else:
            bounds, cells, created = self._alloc.allocate(demo.states)
            rows = np.flatnonzero(created)
            new_cells = cells[rows]
        return bounds, new_cells, rows, cut_segments(self.space, demo, bounds, cells)

    def apply_pending(self, limit=256):
        """Apply up to ``limit`` of the log's pending entries (those that ingest
        processes appended), in the log's order, in one transaction with their
        ``applied`` marks: what the one builder of a library does (:mod:`.builder`).
        Returns ``[(pos, kind, demo_id)]`` applied."""
        entries = self._store.pending(limit)
        if not entries:
            return []
        try:
            with self._store.transaction(), self._store.batched():
                for pos, kind, demo_id in entries:
                    if kind == "add":  # batched: adds' writes commute kind by kind
                        demo = self._store.load_demonstration(demo_id, self.space.dim,
                                                              self.controls.dim)
                        demo.meta.pop("_id", None)
                        self._apply_add(demo, logged_id=demo_id)
                    else:  # a tombstone: the batch's queued inserts go first
                        self._store.flush()
                        self._store.drop_segments_of(demo_id)
                        self._apply_delete(demo_id)
                self._store.mark_applied([pos for pos, _, _ in entries])
                self._store.set_next_segment(self._archive.next_id)
        except BaseException:
            self._load()  # memory back to what was committed
            raise
        return entries

    def delete_demonstration(self, demo_id):
        """Withdraw a demonstration: its archived segments leave the library, its row is
        marked deleted in the log (kept, so ids stay stable). Cells stay."""
        if not self._store.withdraw(demo_id):
            raise KeyError(f"no demonstration {demo_id}")
        self._apply_delete(demo_id)

    def _apply_delete(self, demo_id):
        self._archive.remove_demonstration(demo_id)
        self._n_demos -= 1
        self._router.invalidate()

    def _constructor_params(self):
        return dict(space=self.space, controls=self.controls, **self._sizes(),
                    index_params=self.index_params, preallocated=self.preallocated,
                    policy=self.policy, allocation=self.allocation)

    def rebuild(self, path=None, progress=None, order_seed=None, **changes):
        """A new library from this one's raw log, with parameters changed (e.g.
        ``cell_size=0.03``), at ``path`` (default in memory). The crowd is not asked
        again: every logged demonstration not withdrawn is re-added (together: with
        allocation "cover", the same library whatever their order), in its original
        order, or with ``order_seed`` the crowd's in a shuffled order and the robot's
        practice after them in its own (arrival-order cells: another order is another
        partition of the same data, and practice does not reshuffle the crowd's)."""
        kw = self._constructor_params()
        unknown = set(changes) - set(kw)
        if unknown:
            raise ValueError(f"cannot change {sorted(unknown)}")
        kw.update(changes)
        new = KnowledgeLibrary(path=path, **kw)
        ids = _rebuild_order(self._store, order_seed)
        demos = []
        for demo_id in ids:
            demos.append(self.demonstration(demo_id))
            demos[-1].meta.pop("_id", None)
        new.add_many(demos, progress=progress)
        return new

