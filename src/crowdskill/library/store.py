"""Persistence of a knowledge library: one versioned schema, two engines.

Tables: ``meta`` (schema version, parameters), ``demonstrations`` (the append-only raw
log: every accepted demonstration, whole), ``cells`` (centres in creation order),
``segments`` (the archived segments, i.e. the routing edges' data) and ``edges``
(per-edge counters). Adding a demonstration is one transaction, acknowledged only after
its commit; an idempotency key is unique.

Engines (:func:`open_store` picks one from the location):

- a file path: the embedded default, one SQLite file (WAL, ``synchronous=FULL``), locked
  by the process that has it open (``PATH.lock``); the cell index's snapshot beside it
  (``PATH.index.npz``);
- ``postgresql://...?library=NAME``: one PostgreSQL schema per library
  (:mod:`.store_postgres`), a session advisory lock per library, the snapshot in a table.

The queries are written once (:class:`SQLStore`); an engine supplies the connection,
transactions, the lock, column types, its size on disk and where the snapshot lives.
:func:`load_index` trusts a snapshot only as far as it agrees with the stored cells.
"""
from __future__ import annotations

import io
import json
import os
import sqlite3
import time

import numpy as np

from ..index import DualGraphIndex
from .log import LogQueries, backfill, log_schema

SCHEMA_VERSION = 2
SQLITE_TYPES = {"blob": "BLOB", "real": "REAL", "serial": "INTEGER PRIMARY KEY",
                "xid": "INTEGER NOT NULL DEFAULT 0"}


def schema(blob="BLOB", real="REAL", serial="INTEGER PRIMARY KEY",
           xid="INTEGER NOT NULL DEFAULT 0"):
    """The tables, in an engine's column types (SQLite's REAL is 8 bytes; PostgreSQL
    needs DOUBLE PRECISION for that)."""
    return _v1_tables(blob, real, serial) + log_schema(blob, real, serial, xid)


def migrations(version, types):
    """The statements that upgrade a schema at ``version`` to ``version + 1``, in an
    engine's column ``types``."""
    if version == 1:  # the log in an order a builder can trust (:mod:`.log`)
        return log_schema(**types) + backfill()
    raise ValueError(f"no migration from schema version {version}")


def _v1_tables(blob, real, serial):
    return [
        """CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
        f"""CREATE TABLE IF NOT EXISTS demonstrations (
            id {serial},
            mentor TEXT NOT NULL, task TEXT NOT NULL, source TEXT NOT NULL,
            outcome TEXT NOT NULL, n_points INTEGER NOT NULL, duration {real} NOT NULL,
            meta TEXT NOT NULL, idempotency_key TEXT UNIQUE, received {real} NOT NULL,
            new_cells INTEGER NOT NULL DEFAULT 0, deleted INTEGER NOT NULL DEFAULT 0,
            data {blob} NOT NULL)""",
        """CREATE INDEX IF NOT EXISTS demonstrations_mentor ON demonstrations (mentor)""",
        f"""CREATE TABLE IF NOT EXISTS cells (
            id INTEGER PRIMARY KEY, demo_id INTEGER NOT NULL, state {blob} NOT NULL)""",
        f"""CREATE TABLE IF NOT EXISTS segments (
            id INTEGER PRIMARY KEY, demo_id INTEGER NOT NULL,
            src INTEGER NOT NULL, dst INTEGER NOT NULL, start INTEGER NOT NULL,
            duration {real} NOT NULL, outcome TEXT NOT NULL, data {blob} NOT NULL)""",
        """CREATE INDEX IF NOT EXISTS segments_demo ON segments (demo_id)""",
        """CREATE TABLE IF NOT EXISTS edges (
            src INTEGER NOT NULL, dst INTEGER NOT NULL, seen INTEGER NOT NULL,
            successes INTEGER NOT NULL, PRIMARY KEY (src, dst))""",
    ]


class IdempotencyConflict(ValueError):
    """An idempotency key already stored with another demonstration: a retry must send
    the same upload; another upload under the old key would be lost silently."""


class LibraryLocked(RuntimeError):
    """Another process has this library open: two writers would hand out the same cell
    ids (a library's cells live in its writer's memory)."""


def pack_points(t, states, controls):
    """Data points (t (n,), states (n, D), controls (n, C)) as one float64 blob, row by
    row: [t, state, control] per point."""
    return np.hstack([np.asarray(t, np.float64)[:, None], states, controls]).astype(
        np.float64).tobytes()


def unpack_points(blob, D, C):
    a = np.frombuffer(blob, np.float64).reshape(-1, 1 + D + C)
    return a[:, 0].copy(), a[:, 1:1 + D].copy(), a[:, 1 + D:].copy()


def is_postgres(location):
    return isinstance(location, str) and location.startswith(("postgresql://", "postgres://"))


def redact(location):
    """A location fit for messages and logs: a URL's password (in its user part or its
    query) left out."""
    if not is_postgres(location):
        return str(location)
    from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit
    p = urlsplit(location)
    host = p.hostname or ""
    netloc = (f"{p.username}@" if p.username else "") + host + (f":{p.port}" if p.port else "")
    query = [(k, "***" if k == "password" else v) for k, v in parse_qsl(p.query)]
    return urlunsplit(p._replace(netloc=netloc, query=urlencode(query)))


def open_store(location, create_params=None, writer=True, wait=False):
    """The store at ``location`` (a file path, ``":memory:"``, or a PostgreSQL URL with
    ``library=NAME``); ``create_params``: make the library there if there is none.
    ``writer``: take the library's one writer lock (an ingest process that only appends
    to the log does not); ``wait``: wait for it rather than raise
    :class:`LibraryLocked`."""
    if is_postgres(location):
        from .store_postgres import PostgresStore
        return PostgresStore(location, create_params, writer, wait)
    return SQLiteStore(str(location), create_params, writer, wait)


def store_exists(location):
    """Whether ``location`` holds a crowdskill library."""
    if is_postgres(location):
        from .store_postgres import library_exists
        return library_exists(location)
    return os.path.exists(location) and has_library(location)


class SQLStore(LogQueries):
    """The queries over one library, for any engine with DB-API cursors.

    An engine implements ``_connect``, ``_execute(sql, args)``, ``_executemany``,
    ``_begin``, ``_tables()`` (the table names present), ``_lock(wait)``/``_unlock``,
    ``bytes()``, ``snapshot()`` and ``save_snapshot(index)``, and names its column
    ``types``; SQL is written with ``?`` parameters.
    """

    types = SQLITE_TYPES

    def __init__(self, location, create_params=None, writer=True, wait=False):
        self.location = location
        self.writer = bool(writer)
        try:
            self._connect()
            if self.writer:
                self._lock(wait)
            self._open(create_params)
        except BaseException:
            self.close()
            raise

    def _open(self, create_params):
        version = self._version()
        if version is None:
            if create_params is None:
                raise FileNotFoundError(f"{self}: no crowdskill library here")
            with self.transaction():
                for stmt in self._schema():
                    self._execute(stmt)
                self._set("schema_version", SCHEMA_VERSION)
                self._set("params", create_params)
                self._set("created", time.time())
        else:
            self._migrate(version)

    def __str__(self):
        return redact(self.location)

    def _schema(self):
        return schema(**self.types)

    def _version(self):
        if "meta" not in self._tables():
            return None
        row = self._execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        return None if row is None else int(json.loads(row[0]))

    def _migrate(self, version):
        if version > SCHEMA_VERSION:
            raise ValueError(f"{self}: schema version {version} is newer than this "
                             f"crowdskill ({SCHEMA_VERSION})")
        if version < SCHEMA_VERSION and not self.writer:
            raise ValueError(f"{self}: schema version {version}; open it once with its "
                             f"writer (the builder) to upgrade it to {SCHEMA_VERSION}")
        while version < SCHEMA_VERSION:
            with self.transaction():
                for stmt in migrations(version, self.types):
                    self._execute(stmt)
                version += 1
                self._set("schema_version", version)

    def _set(self, key, value):
        self._execute("INSERT INTO meta VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET "
                      "value = excluded.value", (key, json.dumps(value)))

    def get(self, key, default=None):
        row = self._execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return default if row is None else json.loads(row[0])

    def transaction(self):
        return _Transaction(self)

    def batched(self):
        """Inside a transaction: the many-row writes of adds (new-cell counts, cells,
        segments, evictions, edge counters) are queued and sent at the end (or at
        :meth:`flush`), one statement per kind in the order each kind first came: a
        builder applying a batch of entries pays a few round trips, not a few per entry.
        Adds' writes commute kind by kind (ids are never reused, an eviction removes an
        older segment, the last counter of an edge wins); anything else flushes first."""
        return _Batched(self)

    def flush(self):
        """Send the queued writes now, in their order."""
        if self._buffer:
            buf, self._buffer = self._buffer, {}
            for sql, rows in buf.items():
                self._executemany(sql, rows)

    _buffer = None

    def _many(self, sql, rows):
        rows = list(rows)
        if not rows:
            return
        if self._buffer is not None:
            self._buffer.setdefault(sql, []).extend(rows)
        else:
            self._executemany(sql, rows)

    def close(self):
        if getattr(self, "db", None) is not None:
            self.db.close()
            self.db = None
        self._unlock()

    # -- reads -------------------------------------------------------------------------
    def cells(self):
        rows = self._execute("SELECT id, state FROM cells ORDER BY id").fetchall()
        return [r[0] for r in rows], [np.frombuffer(r[1], np.float64) for r in rows]

    def segments(self):
        return self._execute(
            "SELECT s.id, s.demo_id, s.src, s.dst, s.start, s.duration, s.outcome, s.data, "
            "d.mentor, d.source FROM segments s JOIN demonstrations d ON d.id = s.demo_id "
            "ORDER BY s.id").fetchall()

    def edges(self):
        return self._execute("SELECT src, dst, seen, successes FROM edges").fetchall()

    def demonstration_ids(self, include_deleted=False):
        q = "SELECT id FROM demonstrations" + ("" if include_deleted else " WHERE deleted=0")
        return [r[0] for r in self._execute(q + " ORDER BY id").fetchall()]

    def demonstration(self, demo_id):
        return self._execute(
            "SELECT id, mentor, task, source, outcome, meta, data, deleted, new_cells, "
            "received FROM demonstrations WHERE id=?", (int(demo_id),)).fetchone()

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
        return [dict(zip(cols, r)) for r in self._execute(q + " ORDER BY id", args).fetchall()]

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

    def uploads(self):
        """What each stored (not deleted) demonstration's mentor sent, in id order:
        ``(mentor, idempotency_key, task, source, outcome, meta, data)`` (an audit's
        rows)."""
        return [(r[0], r[1], r[2], r[3], r[4], r[5], bytes(r[6])) for r in self._execute(
            "SELECT mentor, idempotency_key, task, source, outcome, meta, data FROM "
            "demonstrations WHERE deleted=0 ORDER BY id").fetchall()]

    def find_idempotent(self, key, demo=None):
        """The id stored under idempotency ``key`` (None: none). With ``demo`` (validated),
        :class:`IdempotencyConflict` unless that id holds the same upload (its points,
        task, source, outcome and meta)."""
        row = self._execute("SELECT id, task, source, outcome, meta, data FROM demonstrations "
                            "WHERE idempotency_key=?", (key,)).fetchone()
        if row is None:
            return None
        if demo is not None and (
                tuple(row[1:4]) != (demo.task, demo.source, demo.outcome)
                or json.loads(row[4]) != json.loads(json.dumps(demo.meta))
                or bytes(row[5]) != pack_points(demo.t, demo.states, demo.controls)):
            raise IdempotencyConflict(f"Idempotency-Key: demonstration {row[0]} was stored "
                                      "under this key with other content")
        return row[0]

    # -- writes (inside a transaction) --------------------------------------------------
    def insert_demonstration(self, demo, idempotency_key, new_cells, on_conflict=False):
        """Log one demonstration; returns its id (None when ``on_conflict`` and its
        idempotency key is stored already)."""
        row = self._execute(
            "INSERT INTO demonstrations (mentor, task, source, outcome, n_points, "
            "duration, meta, idempotency_key, received, new_cells, data) "
            "VALUES (?,?,?,?,?,?,?,?,?,?,?)"
            + (" ON CONFLICT (idempotency_key) DO NOTHING" if on_conflict else "")
            + " RETURNING id",
            (demo.mentor, demo.task, demo.source, demo.outcome, len(demo),
             float(demo.duration), json.dumps(demo.meta), idempotency_key, time.time(),
             int(new_cells), pack_points(demo.t, demo.states, demo.controls))).fetchone()
        return None if row is None else row[0]

    def insert_cells(self, ids, demo_id, states):
        self._many("INSERT INTO cells (id, demo_id, state) VALUES (?,?,?)",
                          [(int(i), int(demo_id), np.ascontiguousarray(x, np.float64).tobytes())
                           for i, x in zip(ids, states)])

    def insert_segments(self, demo_id, segments):
        self._many(
            "INSERT INTO segments (id, demo_id, src, dst, start, duration, outcome, data) "
            "VALUES (?,?,?,?,?,?,?,?)",
            [(int(s.id), int(demo_id), int(s.src), int(s.dst), int(s.start), float(s.duration),
              s.outcome, pack_points(s.t, s.states, s.controls)) for s in segments])

    def delete_segments(self, ids):
        self._many("DELETE FROM segments WHERE id=?", [(int(sid),) for sid in ids])

    def put_edges(self, rows):
        """Edge counters ``(src, dst, seen, successes)``, inserted or replaced."""
        self._many(
            "INSERT INTO edges VALUES (?,?,?,?) ON CONFLICT (src, dst) DO UPDATE SET "
            "seen = excluded.seen, successes = excluded.successes",
            [tuple(int(v) for v in r) for r in rows])

    def withdraw(self, demo_id):
        """Mark a demonstration deleted, drop its segments and log the tombstone, applied
        (the embedded library); False if there is none."""
        with self.transaction():
            n = self.mark_deleted(demo_id)
            if n:
                self.drop_segments_of(demo_id)
                self.append_log("delete", demo_id, applied=True)
        return n

    def library_bytes(self):
        """Payload of the knowledge tables (cells, segments, edges), in bytes."""
        q = self._execute
        cells = q("SELECT COALESCE(SUM(LENGTH(state)) + 16 * COUNT(*), 0) FROM cells").fetchone()[0]
        segs = q("SELECT COALESCE(SUM(LENGTH(data)) + 48 * COUNT(*), 0) FROM segments").fetchone()[0]
        edges = q("SELECT 32 * COUNT(*) FROM edges").fetchone()[0]
        return int(cells + segs + edges)

    def log_bytes(self):
        """Payload of the raw demonstration log, in bytes."""
        return int(self._execute("SELECT COALESCE(SUM(LENGTH(data)), 0) FROM "
                                 "demonstrations").fetchone()[0])


class SQLiteStore(SQLStore):
    """One library's SQLite file (the embedded default), or ``":memory:"``."""

    def _connect(self):
        self.db = sqlite3.connect(self.location, isolation_level=None, timeout=30,
                                  check_same_thread=False)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")

    def _execute(self, sql, args=()):
        return self.db.execute(sql, args)

    def _executemany(self, sql, rows):
        return self.db.executemany(sql, rows)

    def _begin(self):
        self.db.execute("BEGIN IMMEDIATE")
        # writers are serialised: the next position numbers this transaction's entries
        # (unique, increasing in commit order), as PostgreSQL's transaction id does there
        try:
            self._txn_xid = self.db.execute("SELECT COALESCE(MAX(pos), 0) + 1 FROM log"
                                            ).fetchone()[0]
        except sqlite3.OperationalError:  # the schema is being made: no log yet
            self._txn_xid = None

    def _tables(self):
        try:
            return {r[0] for r in self.db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{self}: not a crowdskill library ({e})") from e

    def _lock(self, wait=False):
        """An exclusive lock on ``PATH.lock`` for as long as the store is open (the
        kernel releases it when the process dies, however it dies)."""
        self._lockfile = None
        if self.location == ":memory:":
            return
        import fcntl
        f = open(self.location + ".lock", "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            f.seek(0)
            who = f.read().strip() or "another process"
            f.close()
            raise LibraryLocked(f"{self} is open in {who}; one process writes a library "
                                "(the service answers reads: GET /v1/libraries/NAME)") from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}")
        f.flush()
        self._lockfile = f

    def _unlock(self):
        if getattr(self, "_lockfile", None) is not None:
            self._lockfile.close()
            self._lockfile = None

    def bytes(self):
        page = self.db.execute("PRAGMA page_count").fetchone()[0]
        size = self.db.execute("PRAGMA page_size").fetchone()[0]
        free = self.db.execute("PRAGMA freelist_count").fetchone()[0]
        return (page - free) * size

    def _snapshot_path(self):
        return None if self.location == ":memory:" else self.location + ".index.npz"

    def snapshot(self):
        """The index snapshot to read (a path), or None."""
        p = self._snapshot_path()
        return p if p and os.path.exists(p) else None

    def save_snapshot(self, index):
        """Write the index snapshot atomically (nothing for a library in memory)."""
        p = self._snapshot_path()
        if p:
            index.save(p + ".tmp")
            os.replace(p + ".tmp", p)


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
    """The cell index of the encoded cell centres ``Z`` (n, E): the snapshot's (a path
    or a binary file) if it holds a prefix of them at this cell size, with the newer
    cells inserted; else rebuilt from ``Z``."""
    n = len(Z)
    index = None
    if snapshot is not None:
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


def snapshot_bytes(index):
    """An index snapshot as bytes (for a store that keeps it in a table)."""
    buf = io.BytesIO()
    index.save(buf)
    return buf.getvalue()


class _Batched:
    def __init__(self, store):
        self.store = store

    def __enter__(self):
        self.store._buffer = {}
        return self.store

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.store.flush()
        self.store._buffer = None
        return False


class _Transaction:
    def __init__(self, store):
        self.store = store

    def __enter__(self):
        self.store._begin()
        return self.store

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.store._execute("COMMIT")
            return False
        try:
            self.store._execute("ROLLBACK")
        except Exception:  # a dead connection: the first error is the one to report
            pass
        return False
