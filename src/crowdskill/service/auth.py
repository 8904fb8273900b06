"""Mentor tokens, stored hashed (SHA-256 of a random 32-byte token): in ``auth.sqlite``
under the service's data folder, or, with ``--store postgresql://...``, in the server's
``crowdskill_auth`` schema, so that every ingest process sees the same tokens; there the
rate limits live too (:class:`SharedRateLimiter`), so that a mentor who spreads requests
over many ingest processes gets the same budget as on one."""
from __future__ import annotations

import hashlib
import secrets
import sqlite3
import threading
import time
from pathlib import Path


def _hash(token):
    return hashlib.sha256(token.encode()).hexdigest()


class Tokens:
    """``Tokens(path)`` (an SQLite file) or ``Tokens("postgresql://...")``."""

    def __init__(self, location):
        from ..library.store import is_postgres
        location = str(location)
        self.pg = is_postgres(location)
        if self.pg:
            import psycopg
            self.db = psycopg.connect(location, autocommit=True)
            self.db.execute("CREATE SCHEMA IF NOT EXISTS crowdskill_auth")
            self.db.execute("SET search_path TO crowdskill_auth")
        else:
            folder = Path(location).parent
            if location != ":memory:" and not folder.is_dir():
                raise FileNotFoundError(f"{location}: no folder {folder} for the tokens file")
            self.db = sqlite3.connect(location, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("CREATE TABLE IF NOT EXISTS tokens (hash TEXT PRIMARY KEY, "
                        "mentor TEXT NOT NULL, admin INTEGER NOT NULL, created "
                        "DOUBLE PRECISION NOT NULL)")
        self.lock = threading.Lock()

    def _q(self, sql, args):
        return self.db.execute(sql.replace("?", "%s") if self.pg else sql, args)

    def add(self, mentor, admin=False):
        """A new token for ``mentor``; only its hash is kept."""
        if not mentor or not isinstance(mentor, str) or len(mentor) > 100:
            raise ValueError("mentor must be a non-empty name of at most 100 characters")
        token = secrets.token_urlsafe(32)
        with self.lock:
            self._q("INSERT INTO tokens VALUES (?,?,?,?)",
                    (_hash(token), mentor, int(admin), time.time()))
        return token

    def add_many(self, mentors):
        """New tokens for many mentors in one transaction (a benchmark's crowd)."""
        toks = [secrets.token_urlsafe(32) for _ in mentors]
        rows = [(_hash(t), m, 0, time.time()) for t, m in zip(toks, mentors)]
        with self.lock:
            if self.pg:
                with self.db.transaction(), self.db.cursor() as cur:
                    cur.executemany("INSERT INTO tokens VALUES (%s,%s,%s,%s)", rows)
            else:
                with self.db:
                    self.db.execute("BEGIN")
                    self.db.executemany("INSERT INTO tokens VALUES (?,?,?,?)", rows)
        return toks

    def revoke(self, mentor):
        """Drop every token of ``mentor``; returns how many there were."""
        with self.lock:
            return self._q("DELETE FROM tokens WHERE mentor=?", (mentor,)).rowcount

    def lookup(self, token):
        """``(mentor, admin)`` of a token, or None."""
        if not token:
            return None
        with self.lock:
            row = self._q("SELECT mentor, admin FROM tokens WHERE hash=?",
                          (_hash(token),)).fetchone()
        return None if row is None else (row[0], bool(row[1]))


class RateLimiter:
    """Token bucket per key: ``per_minute`` requests, bursts up to the same."""

    def __init__(self, per_minute):
        self.rate = per_minute / 60.0
        self.cap = float(per_minute)
        self.state = {}
        self.lock = threading.Lock()

    def allow(self, key):
        now = time.monotonic()
        with self.lock:
            tokens, last = self.state.get(key, (self.cap, now))
            tokens = min(self.cap, tokens + (now - last) * self.rate)
            if tokens < 1.0:
                self.state[key] = (tokens, now)
                return False
            self.state[key] = (tokens - 1.0, now)
            return True


class SharedRateLimiter:
    """:class:`RateLimiter`'s token bucket kept on the PostgreSQL server (the
    ``crowdskill_auth.rate`` table, keyed by the token's hash, timed by the server's
    clock), one atomic upsert per request, so that every ingest process draws on the
    same bucket. Bucket updates skip the flush to disk: a bucket lost in a crash only
    refills early."""

    def __init__(self, url, per_minute):
        import psycopg
        self.rate = per_minute / 60.0
        self.cap = float(per_minute)
        self.db = psycopg.connect(url, autocommit=True)
        self.db.execute("CREATE SCHEMA IF NOT EXISTS crowdskill_auth")
        self.db.execute("SET search_path TO crowdskill_auth")
        self.db.execute("SET synchronous_commit TO off")
        self.db.execute("CREATE TABLE IF NOT EXISTS rate (key TEXT PRIMARY KEY, tokens "
                        "DOUBLE PRECISION NOT NULL, last DOUBLE PRECISION NOT NULL, "
                        "ok BOOLEAN NOT NULL)")
        self.lock = threading.Lock()

    def allow(self, key):
        refill = "LEAST(%(cap)s, rate.tokens + (excluded.last - rate.last) * %(rate)s)"
        with self.lock:
            return self.db.execute(
                "INSERT INTO rate VALUES (%(key)s, %(cap)s - 1, "
                "EXTRACT(EPOCH FROM clock_timestamp()), TRUE) ON CONFLICT (key) DO UPDATE SET "
                f"tokens = CASE WHEN {refill} >= 1 THEN {refill} - 1 ELSE {refill} END, "
                f"ok = {refill} >= 1, last = excluded.last RETURNING ok",
                {"key": _hash(key), "cap": self.cap, "rate": self.rate}).fetchone()[0]
