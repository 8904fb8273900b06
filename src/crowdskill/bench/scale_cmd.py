"""``crowdskill bench scale``: ingest that scales out, under faults.

A PostgreSQL server (a throw-away cluster unless ``--store`` names one), ingest
processes (``crowdskill serve --store``) and the library's one builder (``crowdskill
build``) on loopback. Many mentors upload the block's demonstrations from worker threads
in bounded retry loops (the same idempotency key on every retry, to whichever ingest
process answers). First one ingest process takes a share of the uploads (the
single-process rate, after an untimed warm-up); then three take an equal share (the
three-process rate, after a short warm-up), with no faults in either window; then
the rest, during which one ingest process and, separately, the builder are SIGKILLed
and restarted. The audit reads the database:
every acknowledged upload stored exactly once (duplicates counted by key and by
content), the builder's lag after the last upload, and the final snapshot against a
library rebuilt offline from the log.
"""
from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .. import progress
from ..evaluation import Provenance, write_result
from .service_cmd import count_duplicates, stored_uploads

LIBRARY = "block"


def register(sub):
    p = sub.add_parser("scale", help="3 ingest processes and a builder on PostgreSQL; "
                                     "10,000 mentors upload 20,000 demonstrations; an "
                                     "ingest process and the builder are killed midway")
    p.add_argument("--store", default=None, metavar="postgresql://...",
                   help="a server to use (default: a throw-away cluster)")
    p.add_argument("--mentors", type=int, default=10_000)
    p.add_argument("--uploads", type=int, default=20_000)
    p.add_argument("--workers", type=int, default=48, help="concurrent uploads")
    p.add_argument("--quick", action="store_true", help="200 mentors, 600 uploads")
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=run)


def bodies(n, seed=0):
    """``n`` distinct block demonstrations as JSON bodies: 200 simulated ones, each
    reused with its controls and states nudged by a few parts per million (inside the
    ranges), so that no two uploads have the same content."""
    from ..envs.block import BlockEnv
    from ..mentors.block import pd_mentor, record
    env = BlockEnv()
    rng = np.random.default_rng(seed)
    base = []
    for i in range(min(n, 200)):
        a, b = rng.uniform(0.1, 0.9, 2)
        base.append(record(env, pd_mentor(b, noise=0.3, rng=rng), [a, 0.0], 40, seed=i))
    out = []
    for k in range(n):
        d = base[k % len(base)]
        x = d.states * (1 + 1e-6 * rng.standard_normal(d.states.shape))
        dd = d.to_dict()
        dd.pop("mentor")
        dd["states"] = x.tolist()
        out.append(json.dumps(dd))
    return out


class Uploads:
    """Worker threads that upload ``work`` (indices into ``bodies``) to the live ingest
    servers, round robin, retrying each upload with its own key until acknowledged."""

    def __init__(self, servers, library, tokens, bodies, n_workers):
        self.servers, self.library = servers, library
        self.tokens, self.bodies = tokens, bodies
        self.n_workers = n_workers
        self.acked, self.latency, self.lock = {}, [], threading.Lock()
        self.errors = 0

    def run(self, work, bar=None):
        import httpx
        queue = list(reversed(work))
        qlock = threading.Lock()

        def worker(w):
            clients = {}
            turn = w
            while True:
                with qlock:
                    if not queue:
                        return
                    k = queue.pop()
                m = k % len(self.tokens)
                headers = {"Authorization": f"Bearer {self.tokens[m]}",
                           "Idempotency-Key": f"u{k}", "Content-Type": "application/json"}
                for _ in range(1000):  # bounded: the servers come back within seconds
                    srv = self.servers[turn % len(self.servers)]
                    turn += 1
                    c = clients.get(srv.url) or clients.setdefault(
                        srv.url, httpx.Client(base_url=srv.url, timeout=30))
                    t0 = time.perf_counter()
                    try:
                        r = c.post("/v1/demonstrations", params={"library": self.library},
                                   content=self.bodies[k], headers=headers)
                    except httpx.HTTPError:
                        with self.lock:
                            self.errors += 1
                        time.sleep(0.05)
                        continue
                    if r.status_code == 201:
                        with self.lock:
                            self.acked[k] = (m, r.json()["id"])
                            self.latency.append(time.perf_counter() - t0)
                        if bar is not None:
                            bar.update(1)
                        break
                    time.sleep(0.05)  # 503 / 429: back off, try again

        t0 = time.perf_counter()
        threads = [threading.Thread(target=worker, args=(w,)) for w in range(self.n_workers)]
        for t in threads:
            t.start()
        return threads, t0


def _wait_acked(up, n, threads):
    while len(up.acked) < n and any(t.is_alive() for t in threads):
        time.sleep(0.01)


def caught_up(location, timeout=120):
    """Wait until the builder has published a snapshot of the whole log (every upload
    acknowledged so far); returns the time it happened (perf_counter), or None at the
    timeout."""
    from ..library.store import open_store
    s = open_store(location, writer=False)
    try:
        deadline = time.perf_counter() + timeout
        while time.perf_counter() < deadline:
            v = s.latest_version()
            if v is not None and v[1] == s.log_length():
                return time.perf_counter()
            time.sleep(0.05)
    finally:
        s.close()
    return None


def _rate(up, work, bar):
    """Upload ``work`` and wait for it; uploads per second over it."""
    threads, t0 = up.run(work, bar)
    for t in threads:
        t.join()
    return len(work) / (time.perf_counter() - t0)


def run(args):
    from ..library import KnowledgeLibrary
    from ..library.builder import differences, replay
    from ..library.store import open_store
    from ..library.store_postgres import location
    from ..service.auth import Tokens
    from ..service.cli import builtin_library
    from ..service.testing import Builder, Server
    from .pg_cluster import ThrowAwayCluster
    if args.quick:
        args.mentors, args.uploads = 200, 600
    prov = Provenance()
    cluster = None
    url = args.store
    if url is None:
        cluster = ThrowAwayCluster()
        url = cluster.start()
    tmp = tempfile.TemporaryDirectory()
    servers, builder = [], None
    n = args.uploads
    # warm-up (untimed), one process timed, three processes timed, then the faults
    cuts = [0, int(0.05 * n), int(0.25 * n), int(0.27 * n), int(0.47 * n), n]
    try:
        print(f"{args.mentors} mentors, {n} uploads, {args.workers} at a time")
        name = f"{LIBRARY}_scale_{int(time.time())}"
        builtin_library(tmp.name, LIBRARY, url, library=name)
        where = location(url, name)
        tokens = Tokens(url).add_many([f"scale-{i}" for i in range(args.mentors)])
        data = bodies(n)
        builder = Builder(url, name).start()
        servers = [Server(tmp.name, store=url, libraries=()).start()]
        up = Uploads(servers, name, tokens, data, args.workers)
        kills = []
        with progress.bar(total=n, desc="uploads", unit="demo") as bar:
            _rate(up, range(cuts[0], cuts[1]), bar)
            rate_one = _rate(up, range(cuts[1], cuts[2]), bar)
            servers += [Server(tmp.name, store=url, libraries=()).start() for _ in range(2)]
            _rate(up, range(cuts[2], cuts[3]), bar)
            rate_three = _rate(up, range(cuts[3], cuts[4]), bar)
            threads, t4 = up.run(range(cuts[4], n), bar)
            faulty = n - cuts[4]
            _wait_acked(up, cuts[4] + faulty // 3, threads)
            kills.append({"process": "ingest-2", "at_upload": len(up.acked)})
            servers[1].kill()
            servers[1].start()
            _wait_acked(up, cuts[4] + 2 * faulty // 3, threads)
            kills.append({"process": "builder", "at_upload": len(up.acked)})
            builder.kill()
            builder.start()
            for t in threads:
                t.join()
            t_last = time.perf_counter()
            rate_kills = faulty / (t_last - t4)
        t_caught = caught_up(where)
        lag = None if t_caught is None else t_caught - t_last
        for s in servers:
            s.stop()
        builder.stop()
        rows = stored_uploads(where)
        st = open_store(where, writer=False)
        stored_ids = set(st.demonstration_ids())
        unbuilt = st.log_length() - st.applied_count()
        latest = st.latest_version()
        snap = KnowledgeLibrary.from_snapshot(st.snapshot_data(latest[0]))
        st.close()
        print("rebuilding the library offline from the log ...")
        ref, id_map = replay(where)
        diff = differences(snap, ref, id_map)
        stored_keys = {(m, k) for m, k, _ in rows}
        lost = {k for k, (m, i) in up.acked.items()
                if i not in stored_ids or (f"scale-{m}", json.dumps([f"scale-{m}", f"u{k}"]))
                not in stored_keys}
        lat = np.array(up.latency) * 1e3
        report = {"mentors": args.mentors, "uploads": n,
                  "acknowledged": len(up.acked), "stored": len(stored_ids),
                  "duplicates": count_duplicates(rows), "lost": len(lost),
                  "ingest_processes": 3,
                  "uploads_per_s": rate_three, "uploads_per_s_one_process": rate_one,
                  "speedup": rate_three / rate_one, "uploads_per_s_with_kills": rate_kills,
                  "rate_windows": {"warm_up": cuts[1] - cuts[0], "one_process": cuts[2] - cuts[1],
                                   "three_warm_up": cuts[3] - cuts[2],
                                   "three_processes": cuts[4] - cuts[3], "with_kills": faulty},
                  "p99_ms": float(np.percentile(lat, 99)), "p50_ms": float(np.median(lat)),
                  "kills": kills, "builder_lag_s": lag, "unbuilt": unbuilt,
                  "snapshot_equals_rebuild": not diff, "snapshot_differences": diff,
                  "cells": snap.n_cells, "snapshot_version": latest[0],
                  "snapshot_entries": latest[1],
                  "connection_errors_retried": up.errors, "workers": args.workers}
    finally:
        for s in servers:
            s.stop()
        if builder is not None:
            builder.stop()
        tmp.cleanup()
        if cluster is not None:
            cluster.stop()
    for k, v in report.items():
        print(f"  {k:<26} {v:.2f}" if isinstance(v, float) else f"  {k:<26} {v}")
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    return 0
