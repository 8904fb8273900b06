"""The library's log in an order a builder can trust, and its published snapshots.

Every change to a library is an entry of the ``log`` table: ``add`` (a demonstration
row of the raw log) or ``delete`` (a tombstone), with ``applied`` set once the library's
cells and segments reflect it. In the embedded library one process logs and applies in
the same transaction. With ingest apart from building (:mod:`.builder`), any number of
ingest processes append entries and one builder per library applies them.

The trap is the order. Sequence numbers are handed out when a transaction inserts, not
when it commits, so a builder that reads ``pos > last`` skips an entry whose transaction
commits late. On PostgreSQL every entry carries its transaction id (``xid8``), and the
builder takes only entries of transactions older than the oldest one still running
(``pg_snapshot_xmin``): those are all finished, and every entry that becomes eligible
later belongs to a younger transaction. Entries are therefore applied in ``(xid, pos)``
order, with no entry ever applied after a younger one, and the order is a property of
the log: an offline rebuild replays the same sequence. SQLite serialises writers, so
there ``pos`` alone is commit order.

Snapshots (``snapshots``: version, the log position it reflects, time, bytes) are what
readers load (:mod:`.snapshot`); the builder keeps the last few.
"""
from __future__ import annotations

import time

KINDS = ("add", "delete")


def log_schema(blob, real, serial, xid):
    """The log's and the snapshots' tables in an engine's column types (``xid``: the
    transaction id column's type and default)."""
    return [
        f"""CREATE TABLE IF NOT EXISTS log (
            pos {serial}, xid {xid}, kind TEXT NOT NULL, demo_id INTEGER NOT NULL,
            applied INTEGER NOT NULL DEFAULT 0)""",
        """CREATE INDEX IF NOT EXISTS log_pending ON log (xid, pos) WHERE applied = 0""",
        """CREATE INDEX IF NOT EXISTS log_demo ON log (demo_id)""",
        f"""CREATE TABLE IF NOT EXISTS snapshots (
            version {serial}, entries INTEGER NOT NULL, created {real} NOT NULL,
            data {blob} NOT NULL)""",
    ]


def backfill():
    """Version 1 -> 2: every logged demonstration (and deletion) was applied already.
    Version 1 kept no order of deletions among the adds, so the history is logged as
    every add, then every deletion: the builder goes on from the stored tables, and a
    :func:`~.builder.replay` of an upgraded library's log is a rebuild, not its tables."""
    return ["INSERT INTO log (kind, demo_id, applied) SELECT 'add', id, 1 FROM "
            "demonstrations ORDER BY id",
            "INSERT INTO log (kind, demo_id, applied) SELECT 'delete', id, 1 FROM "
            "demonstrations WHERE deleted = 1 ORDER BY id"]


class LogQueries:
    """The log's and snapshots' queries, the base of :class:`~.store.SQLStore`. An engine
    supplies ``_finished``: the SQL condition on ``xid`` under which every entry's
    transaction has ended, and the three statement hooks below."""

    _finished = "1 = 1"

    def _execute(self, sql, args=()):
        """Run one statement (``?`` placeholders) and return its cursor."""
        raise NotImplementedError

    def _many(self, sql, rows):
        """Run one statement for every row (queued while the store is batched)."""
        raise NotImplementedError

    def _set(self, key, value):
        """Store ``value`` (JSON) under ``key`` in the library's meta table."""
        raise NotImplementedError

    # the transaction's id for a new entry, where the engine's column has no default
    # that gives one (SQLite: set when a transaction begins); None: the column's default
    _txn_xid = None

    def append_log(self, kind, demo_id, applied):
        """One entry (inside the caller's transaction); returns its position."""
        if kind not in KINDS:
            raise ValueError(f"log entry kind must be one of {KINDS}")
        if self._txn_xid is None:
            return self._execute("INSERT INTO log (kind, demo_id, applied) VALUES (?,?,?) "
                                 "RETURNING pos", (kind, int(demo_id), int(bool(applied)))
                                 ).fetchone()[0]
        return self._execute("INSERT INTO log (kind, demo_id, applied, xid) VALUES "
                             "(?,?,?,?) RETURNING pos", (kind, int(demo_id),
                                                        int(bool(applied)), self._txn_xid)
                             ).fetchone()[0]

    def log_upload(self, demo, idempotency_key):
        """An ingest process's upload (inside the caller's transaction): the raw row
        and its pending entry, or, when the key is known, nothing. Returns ``(id,
        duplicate)``. Two processes with one key race safely: the second waits on the
        key's unique index and finds the first."""
        demo_id = self.insert_demonstration(demo, idempotency_key, 0, on_conflict=True)
        if demo_id is None:
            return self.find_idempotent(idempotency_key, demo), True
        self.append_log("add", demo_id, applied=False)
        return demo_id, False

    def pending(self, limit=256):
        """Entries to apply, in the log's order: ``[(pos, kind, demo_id)]``."""
        return [tuple(r) for r in self._execute(
            f"SELECT pos, kind, demo_id FROM log WHERE applied = 0 AND {self._finished} "
            "ORDER BY xid, pos LIMIT ?", (int(limit),)).fetchall()]

    def mark_applied(self, positions):
        """Mark entries applied (inside the transaction that applied them)."""
        ps = [int(p) for p in positions]
        n = self._execute(f"UPDATE log SET applied = 1 WHERE applied = 0 AND pos IN "
                          f"({','.join('?' * len(ps))})", ps).rowcount
        if n != len(ps):
            raise RuntimeError(f"{self}: {len(ps) - n} of these log entries were applied "
                               "already (two builders?)")

    def log_entries(self):
        """The whole log in its order: ``[(pos, kind, demo_id, applied)]``."""
        return [tuple(r) for r in self._execute(
            "SELECT pos, kind, demo_id, applied FROM log ORDER BY xid, pos").fetchall()]

    def log_transactions(self):
        """The whole log in its order, grouped by the transaction that wrote it:
        ``[[(pos, kind, demo_id), ...], ...]``. A library whose cells are a cover
        allocated each batch's cells together, so a replay adds batch by batch. (SQLite
        libraries made before the transactions were numbered: one group.)"""
        out, last = [], object()
        for pos, kind, demo_id, xid in self._execute(
                "SELECT pos, kind, demo_id, xid FROM log ORDER BY xid, pos").fetchall():
            if xid != last:
                out.append([])
                last = xid
            out[-1].append((pos, kind, demo_id))
        return out

    def log_status(self, demo_id):
        """``{"mentor", "built", "deleted", "new_cells"}`` of a logged demonstration, or
        None."""
        row = self._execute(
            "SELECT d.mentor, l.applied, d.deleted, d.new_cells FROM demonstrations d JOIN "
            "log l ON l.demo_id = d.id AND l.kind = 'add' WHERE d.id = ?",
            (int(demo_id),)).fetchone()
        if row is None:
            return None
        return {"mentor": row[0], "built": bool(row[1]), "deleted": bool(row[2]),
                "new_cells": int(row[3])}

    def applied_count(self):
        """How many entries are applied. Entries are applied in the log's order and an
        entry that becomes pending later sorts after every applied one, so the applied
        entries are always the first ``applied_count()`` of the log: the count says how
        far a library (or a snapshot) reflects it. (The largest applied position does
        not: a transaction may take its id early and its position late.)"""
        return int(self._execute("SELECT COUNT(*) FROM log WHERE applied = 1").fetchone()[0])

    def log_length(self):
        return int(self._execute("SELECT COUNT(*) FROM log").fetchone()[0])

    def count_built(self):
        """Demonstrations the library holds: adds applied less deletions applied."""
        row = self._execute("SELECT COALESCE(SUM(CASE kind WHEN 'add' THEN 1 ELSE -1 END), 0) "
                            "FROM log WHERE applied = 1").fetchone()
        return int(row[0])

    def set_next_segment(self, n):
        self._set("next_segment", int(n))

    def set_new_cells(self, demo_id, n):
        self._many("UPDATE demonstrations SET new_cells = ? WHERE id = ?",
                   [(int(n), int(demo_id))])

    def mark_deleted(self, demo_id):
        """Mark a logged demonstration deleted (the mentor's lists stop showing it at
        once); False if there is none or it was deleted already."""
        return bool(self._execute("UPDATE demonstrations SET deleted = 1 WHERE id = ? AND "
                                  "deleted = 0", (int(demo_id),)).rowcount)

    def drop_segments_of(self, demo_id):
        self._execute("DELETE FROM segments WHERE demo_id = ?", (int(demo_id),))

    # -- snapshots -----------------------------------------------------------------------
    def publish(self, data, entries, keep=3):
        """Store a snapshot (bytes) reflecting the log's first ``entries`` entries; the
        newest ``keep`` stay. Returns its version."""
        with self.transaction():
            v = self._execute("INSERT INTO snapshots (entries, created, data) VALUES (?,?,?) "
                              "RETURNING version", (int(entries), time.time(), data)
                              ).fetchone()[0]
            self._execute("DELETE FROM snapshots WHERE version <= ?", (int(v) - int(keep),))
        return int(v)

    def latest_version(self):
        """``(version, entries)`` of the newest snapshot, or None."""
        row = self._execute("SELECT version, entries FROM snapshots ORDER BY version DESC "
                            "LIMIT 1").fetchone()
        return None if row is None else (int(row[0]), int(row[1]))

    def snapshot_data(self, version):
        row = self._execute("SELECT data FROM snapshots WHERE version = ?",
                            (int(version),)).fetchone()
        return None if row is None else bytes(row[0])
