"""``crowdskill bench service``: concurrent mentors uploading over loopback, a SIGKILL of
the server in the middle, a restart, and an audit of what was acknowledged; then eight
mentors teleoperating the bottle at once, their frame times alone and while 8 MiB
uploads arrive."""
from __future__ import annotations

import hashlib
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..evaluation import Provenance, write_result


def register(sub):
    p = sub.add_parser("service", help="32 mentors upload 1,000 demonstrations; the server is "
                                       "killed and restarted in the middle")
    p.add_argument("--quick", action="store_true", help="8 mentors, 200 uploads; 4 s of "
                                                        "teleoperation a phase")
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=run)


def stored_uploads(location):
    """``(mentor, idempotency_key, content hash)`` of every demonstration stored (not
    deleted) in the library at ``location`` (a file, or a PostgreSQL location); the
    content is everything the mentor sent (not the server's id or receive time)."""
    from ..library.store import is_postgres, open_store
    if not is_postgres(location) and not Path(location).is_file():
        raise FileNotFoundError(location)
    store = open_store(str(location), writer=False)  # a killed server's WAL is replayed
    try:
        rows = store.uploads()
    finally:
        store.close()
    out = []
    for mentor, key, *content in rows:
        h = hashlib.sha256()
        for part in content:
            b = part if isinstance(part, bytes) else str(part).encode()
            h.update(len(b).to_bytes(8, "little") + b)
        out.append((mentor, key, h.hexdigest()))
    return out


def count_duplicates(rows):
    """Stored copies beyond the first of one upload: a row repeats an upload when an
    earlier row has the same mentor and idempotency key, or the same content."""
    seen_keys, seen_content, dup = set(), set(), 0
    for mentor, key, content in rows:
        k = None if key is None else (mentor, key)
        if (k is not None and k in seen_keys) or content in seen_content:
            dup += 1
        if k is not None:
            seen_keys.add(k)
        seen_content.add(content)
    return dup


def run(args):
    prov = Provenance()
    import httpx

    from ..envs.block import BlockEnv
    from ..mentors.block import pd_mentor, record
    from ..service.testing import Server, add_mentor
    n_mentors, n_uploads = (8, 200) if args.quick else (32, 1000)
    env = BlockEnv()
    rng = np.random.default_rng(0)
    bodies = []
    for i in range(n_uploads):
        a, b = rng.uniform(0.1, 0.9, 2)
        d = record(env, pd_mentor(b, noise=0.3, rng=rng), [a, 0.0], 60, seed=i).to_dict()
        d.pop("mentor")
        bodies.append(json.dumps(d))
    with tempfile.TemporaryDirectory() as tmp:
        toks = [add_mentor(tmp, f"mentor-{i}") for i in range(n_mentors)]
        srv = Server(tmp, libraries=("block", "bottle")).start()
        acked, lat, lock = {}, [], threading.Lock()
        restarts = [0]
        done = threading.Event()
        work = list(range(n_uploads))

        def mentor(m):
            c = httpx.Client(base_url=srv.url, timeout=30)
            mine = work[m::n_mentors]
            for k in mine:
                key = f"u{k}"
                for attempt in range(200):  # retry with the same key until acknowledged
                    t0 = time.perf_counter()
                    try:
                        r = c.post("/v1/demonstrations", params={"library": "block"},
                                   content=bodies[k], headers={"Authorization": f"Bearer {toks[m]}",
                                                               "Idempotency-Key": key,
                                                               "Content-Type": "application/json"})
                    except httpx.HTTPError:
                        time.sleep(0.1)
                        continue
                    if r.status_code == 201:
                        with lock:
                            acked[(m, key)] = r.json()["id"]
                            lat.append(time.perf_counter() - t0)
                        break
                    time.sleep(0.05)

        t_start = time.perf_counter()
        threads = [threading.Thread(target=mentor, args=(m,)) for m in range(n_mentors)]
        for t in threads:
            t.start()
        while len(acked) < n_uploads // 2:
            time.sleep(0.02)
        srv.kill()
        srv.start()
        restarts[0] += 1
        for t in threads:
            t.join()
        elapsed = time.perf_counter() - t_start
        c = httpx.Client(base_url=srv.url, timeout=60)
        stored = []
        for m in range(n_mentors):
            rows = c.get("/v1/libraries/block/demonstrations",
                         headers={"Authorization": f"Bearer {toks[m]}"}).json()["demonstrations"]
            stored.extend(r["id"] for r in rows)
        srv.stop()
        # the same upload stored twice has two ids, so count repeats by what was sent
        duplicates = count_duplicates(stored_uploads(Path(tmp) / "libraries" / "block.sqlite"))
        # then teleoperation, after the audit: its large uploads are not the audit's
        srv.start()
        try:
            teleop = {phase: teleoperate(srv, toks, n_sessions=8,
                                         seconds=4 if args.quick else 12, uploads=large)
                      for phase, large in (("alone", 0), ("while_uploading", 2))}
        finally:
            srv.stop()
    ids = list(acked.values())
    report = {"mentors": n_mentors, "uploads": n_uploads, "acknowledged": len(acked),
              "stored": len(stored), "duplicates": duplicates,
              "lost": len(set(ids) - set(stored)),
              "uploads_per_s": len(acked) / elapsed,
              "p99_ms": float(np.percentile(np.array(lat) * 1e3, 99)),
              "p50_ms": float(np.median(np.array(lat) * 1e3)), "restarts": restarts[0],
              "teleop": teleop}
    for k, v in report.items():
        if k != "teleop":
            print(f"  {k:<14} {v:.1f}" if isinstance(v, float) else f"  {k:<14} {v}")
    for phase, t in teleop.items():
        print(f"  teleop {phase}: {t['sessions']} sessions, {t['frames_per_s_min']:.1f} frames/s "
              f"at the slowest, frame time p99 {t['frame_p99_ms']:.1f} ms "
              f"(max {t['frame_max_ms']:.1f}), {t['large_uploads']} uploads of 8 MiB")
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    return 0


def large_body(size=8 * 2 ** 20 - 4096):
    """A JSON demonstration of the block just under the service's 8 MiB limit (20,000
    points, the rest a meta field): what a careless client sends, and it is stored."""
    n = 20_000
    rng = np.random.default_rng(1)
    d = {"t": (np.arange(n) * 0.01).tolist(), "states": rng.uniform(0.1, 0.9, (n, 2)).tolist(),
         "controls": rng.uniform(-1, 1, (n, 1)).tolist(), "meta": {"pad": ""}}
    d["meta"]["pad"] = "x" * (size - len(json.dumps(d)))
    return json.dumps(d)


def teleoperate(srv, toks, n_sessions, seconds, uploads):
    """``n_sessions`` mentors at once on the bottle's teleoperation socket for
    ``seconds`` (each answers every frame at once, holding the tool still), while
    ``uploads`` clients post 8 MiB bodies back to back; the time between two frames a
    mentor receives (the page's control period, 20 ms), in ms."""
    import httpx
    from websockets.sync.client import connect
    body, stop = large_body(), threading.Event()
    gaps, rates, sent = [], [], [0]
    lock = threading.Lock()

    def mentor(i):
        # the scene of the first frame is some 10 kB; the service caps what it receives
        # the page's socket: the teleoperation process's (``serve``'s default)
        with connect(srv.teleop_url.replace("http", "ws") + "/v1/teleop/bottle",
                     max_size=2 ** 22) as ws:
            ws.send(json.dumps({"token": toks[i % len(toks)]}))
            times = []
            while True:
                f = json.loads(ws.recv(timeout=30))
                if "error" in f or f.get("done"):
                    raise RuntimeError(f"teleoperation ended early: {f}")
                times.append(time.perf_counter())
                # timed from the first frame: the process's first session loads MuJoCo
                last = times[-1] >= times[0] + seconds
                ws.send(json.dumps({"stop": True} if last else {"command": [0.0] * 6}))
                if last:
                    break
        d = np.diff(times[1:])  # from the second frame: the first waits for the scene
        with lock:
            gaps.extend(d.tolist())
            rates.append(len(d) / max(d.sum(), 1e-9))

    def uploader(i):
        c = httpx.Client(base_url=srv.url, timeout=120)
        while not stop.is_set():
            r = c.post("/v1/demonstrations", params={"library": "block"}, content=body,
                       headers={"Authorization": f"Bearer {toks[i % len(toks)]}",
                                "Content-Type": "application/json"})
            if r.status_code != 201:
                raise RuntimeError(f"an 8 MiB upload answered {r.status_code}: {r.text[:200]}")
            with lock:
                sent[0] += 1

    errors = []

    def guarded(work, i):
        try:
            work(i)
        except Exception as e:  # noqa: BLE001 -- reported below, not swallowed
            errors.append(repr(e))
            stop.set()

    ups = [threading.Thread(target=guarded, args=(uploader, i), daemon=True)
           for i in range(uploads)]
    for t in ups:
        t.start()
    if uploads:
        time.sleep(1.0)  # the first large body starts the parsing workers
    ms = [threading.Thread(target=guarded, args=(mentor, i)) for i in range(n_sessions)]
    for t in ms:
        t.start()
    for t in ms:
        t.join()
    overlapping = sent[0]  # stored while the sessions ran (not the ones after)
    stop.set()
    for t in ups:
        t.join(timeout=120)
    if errors:
        raise RuntimeError(f"the teleoperation benchmark failed: {errors[:3]}")
    g = np.array(gaps) * 1e3
    return {"sessions": n_sessions, "seconds": seconds, "large_uploads": overlapping,
            "frames": len(g), "frames_per_s_min": float(min(rates)),
            "frame_p50_ms": float(np.median(g)), "frame_p99_ms": float(np.percentile(g, 99)),
            "frame_max_ms": float(g.max())}
