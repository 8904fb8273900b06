"""Ingest apart from building: what lets a crowd outgrow one process.

- :class:`LogWriter`: what an ingest process (``crowdskill serve --store ...``) holds
  for a library. It validates a demonstration against the library's spaces and appends
  it to the log in one transaction (raw row and log entry), idempotent by (mentor, key),
  without the library's writer lock: any number of them run at once. A deletion is a
  tombstone in the same log. It reads the newest published snapshot for routes and
  stats, so it never waits for the builder.
- :class:`LibraryBuilder`: the one builder of a library (``crowdskill build``). It takes
  the writer lock (a second builder waits for it), applies the log's pending entries in
  the log's order (:mod:`.log`), and publishes a snapshot (:mod:`.snapshot`) when the
  log goes quiet or ``publish_seconds`` have passed.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from ..demonstrations import Demonstration
from ..space import StateSpace
from .knowledge import KnowledgeLibrary
from .store import open_store


class LogWriter:
    """Appends to one library's log; reads its published snapshots.

    Parameters
    ----------
    location : str
        The library (a PostgreSQL location, or a file).
    refresh_seconds : float
        How often :meth:`library` looks for a newer snapshot.
    """

    def __init__(self, location, refresh_seconds=0.5):
        self.location = str(location)
        self.refresh_seconds = float(refresh_seconds)
        self._store = open_store(self.location, writer=False)
        p = self._store.get("params")
        self.space = StateSpace.from_dict(p["space"])
        self.controls = StateSpace.from_dict(p["controls"])
        self._lock = threading.Lock()       # one connection: one statement at a time
        self._lib, self._version, self._checked = None, None, -float("inf")

    def append(self, demo: Demonstration, idempotency_key=None):
        """Validate and log ``demo``; returns ``(id, duplicate)``. A malformed
        demonstration raises :class:`~crowdskill.demonstrations.DemonstrationError`
        before anything is written."""
        demo = demo.validated(self.space, self.controls)
        with self._lock, self._store.transaction():
            return self._store.log_upload(demo, idempotency_key)

    def delete(self, demo_id):
        """Withdraw a demonstration: marked deleted at once, its segments leave the
        library when the builder applies the tombstone. False if there is none."""
        with self._lock, self._store.transaction():
            if not self._store.mark_deleted(demo_id):
                return False
            self._store.append_log("delete", demo_id, applied=False)
        return True

    def status(self, demo_id):
        """``{"built", "deleted", "new_cells"}`` of a logged demonstration, or None."""
        with self._lock:
            return self._store.log_status(demo_id)

    def demonstrations(self, mentor=None):
        with self._lock:
            return self._store.demonstration_summaries(mentor)

    def library(self):
        """The newest published snapshot as a read-only library, or None before the
        first one; looked for at most every ``refresh_seconds``."""
        now = time.monotonic()
        if now - self._checked >= self.refresh_seconds:
            with self._lock:  # fetch under the connection's lock, decode outside it
                latest = self._store.latest_version()
                self._checked = now
                data = (self._store.snapshot_data(latest[0]) if latest is not None
                        and latest[0] != self._version else None)
            if data is not None:  # None: pruned meanwhile; the next look finds a newer one
                self._lib = KnowledgeLibrary.from_snapshot(data)
                self._version = latest[0]
        return self._lib

    @property
    def version(self):
        """The snapshot version :meth:`library` last loaded (None before one)."""
        return self._version

    def close(self):
        self._store.close()


class LibraryBuilder:
    """The one process that builds a library from its log.

    Parameters
    ----------
    location : str
    publish_seconds : float
        While entries keep arriving, a snapshot at least this often.
    poll_seconds : float
        How long an idle builder sleeps between looks at the log.
    batch : int
        Entries applied per look.
    keep : int
        Snapshots kept in the store.
    """

    def __init__(self, location, publish_seconds=1.0, poll_seconds=0.05, batch=256, keep=3):
        self.location = str(location)
        self.publish_seconds = float(publish_seconds)
        self.poll_seconds = float(poll_seconds)
        self.batch = int(batch)
        self.keep = int(keep)
        self.applied = 0
        self.published = []     # (version, log entries it reflects)

    def run(self, stop=None, once=False, log=None):
        """Build until ``stop`` (a :class:`threading.Event`) is set; with ``once``, until
        the log has nothing pending. Waits for the writer lock first."""
        lib = KnowledgeLibrary.open(self.location, wait=True)
        try:
            dirty, last = True, -float("inf")  # publish at start: readers need a snapshot
            while stop is None or not stop.is_set():
                done = lib.apply_pending(self.batch)
                self.applied += len(done)
                dirty = dirty or bool(done)
                now = time.monotonic()
                if dirty and (not done or now - last >= self.publish_seconds):
                    self.published.append(lib.publish_snapshot(self.keep))
                    dirty, last = False, now
                    if log:
                        log(f"published snapshot {self.published[-1][0]} of the log's "
                            f"first {self.published[-1][1]} entries ({lib.n_cells} cells, "
                            f"{self.applied} applied by this builder)")
                if not done:
                    if once:
                        break
                    time.sleep(self.poll_seconds)
        finally:
            lib.close()
        return self


def replay(location, path=None):
    """The library that the log at ``location`` describes, rebuilt from scratch in the
    log's order (adds and tombstones, applied or not), transaction by transaction: what
    the library itself holds, and what a builder's snapshot must equal once it has
    caught up. (A cover's cells are allocated batch by batch, one ``add_many`` or one
    upload, so the batches are replayed as they came; a cover of everything at once is
    :meth:`~.knowledge.KnowledgeLibrary.rebuild`.) In memory unless ``path``. Returns
    ``(library, ids)``, ``ids`` mapping each logged demonstration's id to its id in the
    replay."""
    src = open_store(str(location), writer=False)
    ids = {}
    try:
        lib = KnowledgeLibrary.from_params(src.get("params"), path=path)
        for txn in src.log_transactions():
            adds = [d for _, kind, d in txn if kind == "add"]
            for d, r in zip(adds, lib.add_many([_logged(src, lib, d) for d in adds])):
                ids[d] = r.demo_id
            for _, kind, d in txn:
                if kind != "add":
                    lib.delete_demonstration(ids[d])
    finally:
        src.close()
    return lib, ids


def _logged(src, lib, demo_id):
    d = src.load_demonstration(demo_id, lib.space.dim, lib.controls.dim)
    d.meta.pop("_id", None)
    return d


def differences(a, b, ids=None):
    """Where libraries ``a`` and ``b`` differ (empty: the same cells, segments and edge
    counters); ``ids`` maps ``a``'s demonstration ids to ``b``'s (see :func:`replay`)."""
    out = []
    if a.n_cells != b.n_cells or not np.array_equal(a.cell_states, b.cell_states):
        out.append(f"cells: {a.n_cells} against {b.n_cells}")
    sa = {s.id: s for s in a.segments()}
    sb = {s.id: s for s in b.segments()}
    if sa.keys() != sb.keys():
        out.append(f"segment ids: {len(sa.keys() ^ sb.keys())} not in both")
    for k in sa.keys() & sb.keys():
        x, y = sa[k], sb[k]
        demo = ids.get(x.demo_id, x.demo_id) if ids else x.demo_id
        if ((demo, x.src, x.dst, x.start, x.outcome) != (y.demo_id, y.src, y.dst, y.start,
                                                         y.outcome)
                or not (np.array_equal(x.t, y.t) and np.array_equal(x.states, y.states)
                        and np.array_equal(x.controls, y.controls))):
            out.append(f"segment {k} differs")
            break
    if sorted(a.edges()) != sorted(b.edges()) or any(
            a.edge_stats(*e) != b.edge_stats(*e) for e in a.edges()):
        out.append("edges or their counters differ")
    return out
