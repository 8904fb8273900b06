"""Persistence of a knowledge library in one SQLite file (WAL mode, versioned schema).

Tables: ``meta`` (schema version, parameters), ``demonstrations`` (the append-only raw
log: every accepted demonstration, whole), ``cells`` (centres in creation order),
``segments`` (the archived segments, i.e. the routing edges' data) and ``edges``
(per-edge counters). Adding a demonstration is one transaction. The cell index's
snapshot lives beside the file (``PATH.index.npz``): :func:`load_index` trusts it only
as far as it agrees with the stored cells.
"""
from __future__ import annotations

import json
import os
import sqlite3
import time

import numpy as np

from ..index import DualGraphIndex

SCHEMA_VERSION = 1

_SCHEMA = [
    """CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS demonstrations (
        id INTEGER PRIMARY KEY,
        mentor TEXT NOT NULL, task TEXT NOT NULL, source TEXT NOT NULL,
        outcome TEXT NOT NULL, n_points INTEGER NOT NULL, duration REAL NOT NULL,
        meta TEXT NOT NULL, idempotency_key TEXT UNIQUE, received REAL NOT NULL,
        new_cells INTEGER NOT NULL DEFAULT 0, deleted INTEGER NOT NULL DEFAULT 0,
        data BLOB NOT NULL)""",
    """CREATE INDEX IF NOT EXISTS demonstrations_mentor ON demonstrations (mentor)""",
    """CREATE TABLE IF NOT EXISTS cells (
        id INTEGER PRIMARY KEY, demo_id INTEGER NOT NULL, state BLOB NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS segments (
        id INTEGER PRIMARY KEY, demo_id INTEGER NOT NULL,
        src INTEGER NOT NULL, dst INTEGER NOT NULL, start INTEGER NOT NULL,
        duration REAL NOT NULL, outcome TEXT NOT NULL, data BLOB NOT NULL)""",
    """CREATE INDEX IF NOT EXISTS segments_demo ON segments (demo_id)""",
    """CREATE TABLE IF NOT EXISTS edges (
        src INTEGER NOT NULL, dst INTEGER NOT NULL, seen INTEGER NOT NULL,
        successes INTEGER NOT NULL, PRIMARY KEY (src, dst))""",
]

# migrations[v] upgrades a schema at version v to v + 1
MIGRATIONS: dict[int, list[str]] = {}


def pack_points(t, states, controls):
    """Data points (t (n,), states (n, D), controls (n, C)) as one float64 blob, row by
    row: [t, state, control] per point."""
    return np.hstack([np.asarray(t, np.float64)[:, None], states, controls]).astype(
        np.float64).tobytes()


def unpack_points(blob, D, C):
    a = np.frombuffer(blob, np.float64).reshape(-1, 1 + D + C)
    return a[:, 0].copy(), a[:, 1:1 + D].copy(), a[:, 1 + D:].copy()


class LibraryLocked(RuntimeError):
    """Another process has this library open: two writers would hand out the same cell
    ids (a library's cells live in its writer's memory)."""


def _lock(path):
    """An exclusive lock on ``PATH.lock`` for as long as the returned file is open (the
    kernel releases it when the process dies, however it dies)."""
    import fcntl
    f = open(path + ".lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        who = f.read().strip() or "another process"
        f.close()
        raise LibraryLocked(f"{path} is open in {who}; one process writes a library (the "
                            "service answers reads: GET /v1/libraries/NAME)") from None
    f.seek(0)
    f.truncate()
    f.write(f"process {os.getpid()}")
    f.flush()
    return f


class Store:
    """One library's SQLite file, locked for this process while open."""

    def __init__(self, path, create_params=None):
        self.path = str(path)
        self._lockfile = None if self.path == ":memory:" else _lock(self.path)
        try:
            self._connect(create_params)
        except BaseException:
            self.close()
            raise

    def _connect(self, create_params):
        self.db = sqlite3.connect(self.path, isolation_level=None, timeout=30,
                                  check_same_thread=False)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")
        version = self._version()
        if version is None:
            if create_params is None:
                raise FileNotFoundError(f"{self.path}: no crowdskill library here")
            with self.transaction():
                for stmt in _SCHEMA:
                    self.db.execute(stmt)
                self._set("schema_version", SCHEMA_VERSION)
                self._set("params", create_params)
                self._set("created", time.time())
        else:
            self._migrate(version)

    def _version(self):
        try:
            row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        except sqlite3.DatabaseError as e:
            if "no such table" in str(e):
                return None
            raise ValueError(f"{self.path}: not a crowdskill library ({e})") from e
        return None if row is None else int(json.loads(row[0]))

    def _migrate(self, version):
        if version > SCHEMA_VERSION:
            raise ValueError(f"{self.path}: schema version {version} is newer than this "
                             f"crowdskill ({SCHEMA_VERSION})")
        while version < SCHEMA_VERSION:
            with self.transaction():
                for stmt in MIGRATIONS[version]:
                    self.db.execute(stmt)
                version += 1
                self._set("schema_version", version)

    def _set(self, key, value):
        self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    def get(self, key, default=None):
        row = self.db.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return default if row is None else json.loads(row[0])

    def transaction(self):
        return _Transaction(self.db)

    def close(self):
        if getattr(self, "db", None) is not None:
            self.db.close()
        if self._lockfile is not None:
            self._lockfile.close()
            self._lockfile = None

    # -- reads -------------------------------------------------------------------------
    def cells(self):
        rows = self.db.execute("SELECT id, state FROM cells ORDER BY id").fetchall()
        return [r[0] for r in rows], [np.frombuffer(r[1], np.float64) for r in rows]

    def segments(self):
        return self.db.execute(
            "SELECT s.id, s.demo_id, s.src, s.dst, s.start, s.duration, s.outcome, s.data, "
            "d.mentor, d.source FROM segments s JOIN demonstrations d ON d.id = s.demo_id "
            "ORDER BY s.id").fetchall()

    def edges(self):
        return self.db.execute("SELECT src, dst, seen, successes FROM edges").fetchall()

    def demonstration_ids(self, include_deleted=False):
        q = "SELECT id FROM demonstrations" + ("" if include_deleted else " WHERE deleted=0")
        return [r[0] for r in self.db.execute(q + " ORDER BY id")]

    def demonstration(self, demo_id):
        return self.db.execute(
            "SELECT id, mentor, task, source, outcome, meta, data, deleted, new_cells, "
            "received FROM demonstrations WHERE id=?", (demo_id,)).fetchone()

    def demonstration_summaries(self, mentor=None):
        """The logged (not deleted) demonstrations as dicts, optionally one mentor's."""
        q = ("SELECT id, mentor, task, source, outcome, n_points, duration, new_cells, received "
             "FROM demonstrations WHERE deleted=0")
        args = ()
        if mentor is not None:
            q += " AND mentor=?"
            args = (mentor,)
        cols = ["id", "mentor", "task", "source", "outcome", "n_points", "duration",
                "new_cells", "received"]
        return [dict(zip(cols, r)) for r in self.db.execute(q + " ORDER BY id", args)]

    def load_demonstration(self, demo_id, D, C):
        """A logged demonstration (states of D, controls of C dimensions), or None."""
        from ..demonstrations import Demonstration
        row = self.demonstration(demo_id)
        if row is None:
            return None
        _, mentor, task, source, outcome, meta, blob, deleted, new_cells, received = row
        t, x, u = unpack_points(blob, D, C)
        d = Demonstration(t, x, u, mentor, task, source, outcome, meta=json.loads(meta))
        d.meta.setdefault("_id", demo_id)
        return d

    def find_idempotent(self, key):
        row = self.db.execute("SELECT id FROM demonstrations WHERE idempotency_key=?",
                              (key,)).fetchone()
        return None if row is None else row[0]

    # -- writes (inside a transaction) --------------------------------------------------
    def insert_demonstration(self, demo, idempotency_key, new_cells):
        """Log one demonstration; returns its id."""
        cur = self.db.execute(
            "INSERT INTO demonstrations (mentor, task, source, outcome, n_points, "
            "duration, meta, idempotency_key, received, new_cells, data) "
            "VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (demo.mentor, demo.task, demo.source, demo.outcome, len(demo),
             demo.duration, json.dumps(demo.meta), idempotency_key, time.time(),
             int(new_cells), pack_points(demo.t, demo.states, demo.controls)))
        return cur.lastrowid

    def insert_cells(self, ids, demo_id, states):
        self.db.executemany("INSERT INTO cells (id, demo_id, state) VALUES (?,?,?)",
                            [(int(i), demo_id, np.ascontiguousarray(x, np.float64).tobytes())
                             for i, x in zip(ids, states)])

    def insert_segments(self, demo_id, segments):
        self.db.executemany(
            "INSERT INTO segments (id, demo_id, src, dst, start, duration, outcome, data) "
            "VALUES (?,?,?,?,?,?,?,?)",
            [(s.id, demo_id, s.src, s.dst, s.start, s.duration, s.outcome,
              pack_points(s.t, s.states, s.controls)) for s in segments])

    def delete_segments(self, ids):
        self.db.executemany("DELETE FROM segments WHERE id=?", [(sid,) for sid in ids])

    def put_edges(self, rows):
        """Edge counters ``(src, dst, seen, successes)``, inserted or replaced."""
        self.db.executemany("INSERT OR REPLACE INTO edges VALUES (?,?,?,?)", rows)

    def withdraw(self, demo_id):
        """Mark a demonstration deleted and drop its segments; False if there is none."""
        with self.transaction() as db:
            n = db.execute("UPDATE demonstrations SET deleted=1 WHERE id=? AND deleted=0",
                           (demo_id,)).rowcount
            if n:
                db.execute("DELETE FROM segments WHERE demo_id=?", (demo_id,))
        return bool(n)

    def library_bytes(self):
        """Payload of the knowledge tables (cells, segments, edges), in bytes."""
        q = self.db.execute
        cells = q("SELECT COALESCE(SUM(LENGTH(state)) + 16 * COUNT(*), 0) FROM cells").fetchone()[0]
        segs = q("SELECT COALESCE(SUM(LENGTH(data)) + 48 * COUNT(*), 0) FROM segments").fetchone()[0]
        edges = q("SELECT 32 * COUNT(*) FROM edges").fetchone()[0]
        return int(cells + segs + edges)

    def log_bytes(self):
        """Payload of the raw demonstration log, in bytes."""
        return int(self.db.execute("SELECT COALESCE(SUM(LENGTH(data)), 0) FROM "
                                   "demonstrations").fetchone()[0])

    def bytes(self):
        page = self.db.execute("PRAGMA page_count").fetchone()[0]
        size = self.db.execute("PRAGMA page_size").fetchone()[0]
        free = self.db.execute("PRAGMA freelist_count").fetchone()[0]
        return (page - free) * size


def has_library(path):
    """Whether ``path`` holds a crowdskill library (an SQLite file with our schema)."""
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


def load_index(Z, cell_size, snapshot=None, **index_params):
    """The cell index of the encoded cell centres ``Z`` (n, E): the snapshot's if it
    holds a prefix of them at this cell size, with the newer cells inserted; else
    rebuilt from ``Z``."""
    n = len(Z)
    index = None
    if snapshot and os.path.exists(snapshot):
        try:
            index = DualGraphIndex.load(snapshot)
            k = len(index)
            if (k > n or index.dim != Z.shape[1] or index.cell_size != cell_size
                    or not np.array_equal(index.centres, Z[:k])):
                index = None
        except (ValueError, KeyError, IndexError):  # unreadable: the store rebuilds it
            index = None
    if index is None:
        index = DualGraphIndex(Z.shape[1], cell_size, capacity=max(n, 1024), **index_params)
    if len(index) < n:
        index.insert_batch(Z[len(index):])
    return index


def save_index(index, snapshot):
    """Write the index snapshot atomically."""
    tmp = snapshot + ".tmp"
    index.save(tmp)
    os.replace(tmp, snapshot)


class _Transaction:
    def __init__(self, db):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.db.execute("COMMIT")
        else:
            self.db.execute("ROLLBACK")
        return False
