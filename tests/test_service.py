import contextlib
import json
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowdskill.envs.block import BlockEnv
from crowdskill.mentors.block import pd_mentor, record
from crowdskill.service.testing import Server, add_mentor


def demo_json(i, **over):
    env = BlockEnv()
    rng = np.random.default_rng(i)
    a, b = rng.uniform(0.1, 0.9, 2)
    d = record(env, pd_mentor(b, noise=0.2, rng=rng), [a, 0.0], 40, seed=i).to_dict()
    d.pop("mentor")
    d.update(over)
    return d


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("svc")
    tokens = {n: add_mentor(data, n) for n in ("ann", "bob", "x:y", "x")}
    tokens["admin"] = add_mentor(data, "root", admin=True)
    with Server(data) as s:
        yield s, tokens


def H(token, **extra):
    return {"Authorization": f"Bearer {token}", **extra}


def test_upload_stats_route_own_and_delete(server):
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    r = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(1),
               headers=H(tok["ann"], **{"Idempotency-Key": "a1"}))
    assert r.status_code == 201, r.text
    first = r.json()
    again = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(1),
                   headers=H(tok["ann"], **{"Idempotency-Key": "a1"}))
    assert again.json()["id"] == first["id"] and again.json()["duplicate"]
    c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(2), headers=H(tok["bob"]))
    stats = c.get("/v1/libraries/block", headers=H(tok["ann"])).json()
    assert stats["demonstrations"] >= 2 and stats["cells"] > 0
    mine = c.get("/v1/libraries/block/demonstrations", headers=H(tok["ann"])).json()
    assert {d["mentor"] for d in mine["demonstrations"]} == {"ann"}
    assert mine["new_cells"] == sum(d["new_cells"] for d in mine["demonstrations"])
    d = demo_json(1)
    r = c.post("/v1/libraries/block/route", headers=H(tok["ann"]),
               json={"start": d["states"][0], "goal": d["states"][-1]})
    assert r.status_code == 200 and r.json()["cells"], r.text
    r = c.post("/v1/libraries/block/route", headers=H(tok["ann"]),
               json={"start": d["states"][0], "goal": {"region": {"x": [5, 6]}}})
    assert r.status_code == 404 and "goal" in r.text, r.text  # no cell lies in that region
    bobs = c.get("/v1/libraries/block/demonstrations", headers=H(tok["bob"])).json()["demonstrations"]
    assert c.delete(f"/v1/libraries/block/demonstrations/{bobs[0]['id']}",
                    headers=H(tok["ann"])).status_code == 404
    assert c.delete(f"/v1/libraries/block/demonstrations/{first['id']}",
                    headers=H(tok["ann"])).status_code == 200


def test_parquet_upload(server, tmp_path):
    from crowdskill.demonstrations import Demonstration
    from crowdskill.demonstrations.formats import write_parquet
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    before = c.get("/v1/libraries/block", headers=H(tok["ann"])).json()["demonstrations"]
    pq = {"Content-Type": "application/vnd.apache.parquet"}
    write_parquet([Demonstration.from_dict(demo_json(7))], tmp_path / "one.parquet")
    r = c.post("/v1/demonstrations", params={"library": "block"},
               content=(tmp_path / "one.parquet").read_bytes(), headers=H(tok["ann"], **pq))
    assert r.status_code == 201, r.text
    mine = c.get("/v1/libraries/block/demonstrations", headers=H(tok["ann"])).json()
    assert r.json()["id"] in {d["id"] for d in mine["demonstrations"]}
    write_parquet([Demonstration.from_dict(demo_json(i)) for i in (8, 9)], tmp_path / "two.parquet")
    bad = [(b"PAR1 not really", 400), ((tmp_path / "two.parquet").read_bytes(), 422)]
    bob = Demonstration.from_dict(demo_json(10))
    bob.mentor = "bob"
    write_parquet([bob], tmp_path / "bob.parquet")
    bad.append(((tmp_path / "bob.parquet").read_bytes(), 403))
    for body, code in bad:
        r = c.post("/v1/demonstrations", params={"library": "block"}, content=body,
                   headers=H(tok["ann"], **pq))
        assert r.status_code == code, r.text
    after = c.get("/v1/libraries/block", headers=H(tok["ann"])).json()["demonstrations"]
    assert after == before + 1


def test_bad_requests_are_4xx_and_change_nothing(server):
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    before = c.get("/v1/libraries/block", headers=H(tok["ann"])).json()["demonstrations"]
    bad = demo_json(3)
    bad["states"][4][1] = float("nan")
    cases = [
        (dict(content=b"{not json", headers=H(tok["ann"])), 400),
        (dict(content=json.dumps(bad), headers=H(tok["ann"])), 422),
        (dict(json=demo_json(3, mentor="bob"), headers=H(tok["ann"])), 403),
        (dict(json=demo_json(3), headers=H("wrong")), 401),
        (dict(json=demo_json(3)), 401),
        (dict(json=demo_json(3, states=[[0.1]] * 41), headers=H(tok["ann"])), 422),
        (dict(content=b"x" * (9 * 2 ** 20), headers=H(tok["ann"])), 413),
    ]
    for kw, code in cases:
        r = c.post("/v1/demonstrations", params={"library": "block"}, **kw)
        assert r.status_code == code, (code, r.text[:300])
    r = c.post("/v1/demonstrations", params={"library": "block"}, content=json.dumps(bad),
               headers=H(tok["ann"]))
    assert "states" in r.text and "row" in r.text
    r = c.post("/v1/demonstrations", params={"library": "nope"}, json=demo_json(3), headers=H(tok["ann"]))
    assert r.status_code == 404
    after = c.get("/v1/libraries/block", headers=H(tok["ann"])).json()["demonstrations"]
    assert after == before


def test_rate_limit(tmp_path):
    t = add_mentor(tmp_path, "eve")
    with Server(tmp_path, rate_per_minute=5) as s:
        codes = [httpx.get(s.url + "/v1/libraries/block", headers=H(t)).status_code
                 for _ in range(8)]
    assert codes == [200] * 5 + [429] * 3  # 5 a minute: one back every 12 s


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.text(max_size=5) | st.integers(),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=20)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.dictionaries(st.sampled_from(["t", "states", "controls", "task", "source",
                                             "outcome", "meta", "mentor", "extra"]),
                            json_values, max_size=6))
def test_fuzzed_uploads_never_crash_the_server(server, body):
    s, tok = server
    r = httpx.post(s.url + "/v1/demonstrations", params={"library": "block"},
                   content=json.dumps(body), headers=H(tok["bob"]), timeout=30)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:200])


def test_sigkill_in_the_middle_loses_nothing_acknowledged(tmp_path):
    toks = [add_mentor(tmp_path, f"m{i}") for i in range(8)]
    srv = Server(tmp_path).start()
    acked, lock = {}, threading.Lock()
    stop = threading.Event()

    def mentor(i):
        c = httpx.Client(base_url=srv.url, timeout=10)
        for k in range(40):
            if stop.is_set():
                return
            key = f"{i}-{k}"
            try:
                r = c.post("/v1/demonstrations", params={"library": "block"},
                           json=demo_json(100 * i + k), headers=H(toks[i], **{"Idempotency-Key": key}))
            except httpx.HTTPError:
                continue
            if r.status_code == 201:
                with lock:
                    acked[key] = r.json()["id"]
    threads = [threading.Thread(target=mentor, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    deadline = time.time() + 120
    while len(acked) < 20 and time.time() < deadline:
        threading.Event().wait(0.05)
    n = len(acked)
    srv.kill()
    stop.set()
    for t in threads:
        t.join()
    assert n >= 20, f"only {n} uploads acknowledged in 120 s"
    srv.start()
    try:
        c = httpx.Client(base_url=srv.url, timeout=30)
        stored = {}
        for i in range(8):
            for d in c.get("/v1/libraries/block/demonstrations", headers=H(toks[i])).json()["demonstrations"]:
                stored.setdefault(d["mentor"], []).append(d["id"])
        ids = sorted(x for v in stored.values() for x in v)
        assert set(acked.values()) <= set(ids)
        # no upload stored twice (ids are keys, so count by mentor + key and by content)
        from crowdskill.bench.service_cmd import count_duplicates, stored_uploads
        rows = stored_uploads(tmp_path / "libraries" / "block.sqlite")
        assert len(rows) == len(ids) and count_duplicates(rows) == 0
        # a retry with the same idempotency key lands once
        key, did = next(iter(acked.items()))
        i = int(key.split("-")[0])
        r = c.post("/v1/demonstrations", params={"library": "block"},
                   json=demo_json(100 * i + int(key.split("-")[1])),
                   headers=H(toks[i], **{"Idempotency-Key": key}))
        assert r.json()["id"] == did and r.json()["duplicate"]
    finally:
        srv.stop()


def test_service_benchmark_counts_an_upload_stored_twice(tmp_path):
    """The benchmark's "duplicates": rows repeating an upload (same mentor and key, or
    the same content), read from the library file; ids alone are always distinct."""
    from crowdskill.bench.service_cmd import count_duplicates, stored_uploads
    from crowdskill.demonstrations import Demonstration
    from crowdskill.library import KnowledgeLibrary
    env = BlockEnv()
    p = tmp_path / "block.sqlite"
    lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                           segment_points=5, path=p)
    demos = [Demonstration.from_dict(dict(demo_json(i), mentor="ann")) for i in range(3)]
    for i, d in enumerate(demos):
        lib.add(d, idempotency_key=f"ann:u{i}")
    lib.close()
    rows = stored_uploads(p)
    assert len(rows) == 3 and count_duplicates(rows) == 0
    lib = KnowledgeLibrary.open(p)
    assert lib.add(demos[0], idempotency_key="ann:u0").duplicate  # the key holds
    lib.add(demos[0], idempotency_key="ann:u0-retry")  # the same upload under a new key
    lib.add(demos[1])                                  # and with none
    lib.close()
    rows = stored_uploads(p)
    assert len(rows) == 5 and len({r[2] for r in rows}) == 3
    assert count_duplicates(rows) == 2
    # a key repeated by one mentor is a duplicate whatever the content; by two, not
    assert count_duplicates([("ann", "k", "a"), ("ann", "k", "b")]) == 1
    assert count_duplicates([("ann", "k", "a"), ("bob", "k", "b"), ("bob", None, "c")]) == 0


def test_the_service_benchmark_times_teleoperation_while_8_mib_uploads_are_stored(tmp_path):
    """``bench service``'s teleoperation phase: every session's frames are timed, and the
    large uploads it reports were stored (an upload the service refused would stop it)."""
    from crowdskill.bench.service_cmd import teleoperate
    toks = [add_mentor(tmp_path, f"m{i}") for i in range(2)]
    with Server(tmp_path, libraries=("block", "bottle")) as srv:
        r = teleoperate(srv, toks, n_sessions=2, seconds=3, uploads=1)
        n = len(httpx.get(srv.url + "/v1/libraries/block/demonstrations",
                          headers={"Authorization": f"Bearer {toks[0]}"}).json()["demonstrations"])
    # the uploads counted are those stored while the sessions ran, and each session ran
    assert r["sessions"] == 2 and 1 <= r["large_uploads"] <= n
    assert r["frames"] >= 2 * 20 and r["frames_per_s_min"] > 5


def test_idempotency_keys_are_mentor_key_pairs(server):
    """Mentor "x:y" with key "k" and mentor "x" with key "y:k" are two uploads (a key
    built as "mentor:key" made the second a duplicate of the first, silently dropped)."""
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    a = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(20),
               headers=H(tok["x:y"], **{"Idempotency-Key": "k"}))
    b = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(21),
               headers=H(tok["x"], **{"Idempotency-Key": "y:k"}))
    assert a.status_code == b.status_code == 201, (a.text, b.text)
    assert not b.json()["duplicate"] and b.json()["id"] != a.json()["id"]
    again = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(21),
                   headers=H(tok["x"], **{"Idempotency-Key": "y:k"}))
    assert again.json()["duplicate"] and again.json()["id"] == b.json()["id"]
    long = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(22),
                  headers=H(tok["x"], **{"Idempotency-Key": "k" * 201}))
    assert long.status_code == 422  # refused, not cut to a prefix another key may share


def test_a_bad_library_definition_leaves_no_file(server):
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    space = {"names": ["x", "v"], "low": [0, -1], "high": [1, 1]}
    control = {"names": ["f"], "low": [-1], "high": [1]}
    body = {"name": "fresh", "space": space, "controls": control, "cell_size": 0}
    r = c.post("/v1/libraries", json=body, headers=H(tok["admin"]))
    assert r.status_code == 422 and "cell_size" in r.text, r.text
    assert not list((Path(s.data) / "libraries").glob("fresh*"))
    for bad, v in (("segment_points", "1e400"), ("max_segments_per_edge", "1e400"),
                   ("segment_points", str(10 ** 30))):  # JSON's 1e400 reads as inf
        raw = json.dumps({**body, "cell_size": 0.05, bad: 1}).replace(f'"{bad}": 1', f'"{bad}": {v}')
        r = c.post("/v1/libraries", content=raw,
                   headers=H(tok["admin"], **{"Content-Type": "application/json"}))
        assert r.status_code == 422 and bad in r.text, r.text
        assert not list((Path(s.data) / "libraries").glob("fresh*"))
    r = c.post("/v1/libraries", json={**body, "cell_size": 0.05}, headers=H(tok["admin"]))
    assert r.status_code == 201, r.text  # the name is free: nothing half-made holds it
    r = c.post("/v1/libraries", json={**body, "name": 7, "cell_size": 0.05},
               headers=H(tok["admin"]))
    assert r.status_code == 422, r.text


def test_a_parquet_upload_is_sized_from_its_footer_before_decoding(server, tmp_path):
    """Two episodes of 12,000 rows each: the row count (24,000 > 20,000) is refused from
    the file's metadata, before the table is decoded (decoded, it would be refused for
    holding two episodes)."""
    from crowdskill.demonstrations import Demonstration
    from crowdskill.demonstrations.formats import write_parquet
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    n = 12_000
    rng = np.random.default_rng(0)
    demos = [Demonstration(0.01 * np.arange(n), np.column_stack(
        [rng.uniform(0.1, 0.9, n), rng.uniform(-0.5, 0.5, n)]), rng.uniform(-1, 1, (n, 1)))
        for _ in range(2)]
    write_parquet(demos, tmp_path / "big.parquet")
    r = c.post("/v1/demonstrations", params={"library": "block"},
               content=(tmp_path / "big.parquet").read_bytes(),
               headers=H(tok["ann"], **{"Content-Type": "application/vnd.apache.parquet"}))
    assert r.status_code == 413 and "24000 points" in r.text, r.text


def test_a_parquet_decode_past_its_memory_or_time_is_refused_and_harms_no_other(tmp_path):
    """Each Parquet upload is decoded in a process of its own, capped in memory and time,
    whatever its footer claims (a footer can be forged to pass the checks above). With a
    16 MiB budget, 300,000 honest rows (within this app's point and body limits, so the
    footer checks pass) are refused 413 and not stored, while four small uploads sent
    beside it are stored; with 512 MiB the same file is stored; with a 1 s limit,
    600,000 rows (about 3 s to decode here) are refused and the next upload is fine."""
    import concurrent.futures

    from fastapi.testclient import TestClient
    from crowdskill.demonstrations import Demonstration
    from crowdskill.demonstrations.formats import write_parquet
    from crowdskill.service.app import create_app

    def parquet(n, name):
        rng = np.random.default_rng(n)
        d = Demonstration(0.01 * np.arange(n), rng.uniform(0.1, 0.9, (n, 2)),
                          rng.uniform(-1, 1, (n, 1)), mentor="ann")
        write_parquet([d], tmp_path / name)
        return (tmp_path / name).read_bytes()

    big, small = parquet(300_000, "big.parquet"), parquet(200, "small.parquet")
    cases = ((16 * 2 ** 20, 30, big, 413, "needs more than the budget"),
             (512 * 2 ** 20, 30, big, 201, ""),
             (512 * 2 ** 20, 1, parquet(600_000, "slow.parquet"), 413, "took longer than 1 s"))
    for k, (budget, seconds, raw, want, why) in enumerate(cases):
        data = tmp_path / str(k)
        data.mkdir()
        _block_library(data).close()
        tok = add_mentor(data, "ann")
        app = create_app(data, max_points=10 ** 6, max_body=64 * 2 ** 20,
                         decode_budget=budget, decode_seconds=seconds)
        head = H(tok, **{"Content-Type": "application/vnd.apache.parquet"})
        with TestClient(app) as client, concurrent.futures.ThreadPoolExecutor(5) as pool:
            post = lambda raw: client.post("/v1/demonstrations", params={"library": "block"},
                                           content=raw, headers=head)
            stored = lambda: client.get("/v1/libraries/block", headers=H(tok)).json()[
                "demonstrations"]
            first = pool.submit(post, raw)
            beside = [pool.submit(post, small) for _ in range(4 if k == 0 else 0)]
            r = first.result()
            assert r.status_code == want and why in r.text, r.text
            answers = [b.result() for b in beside]
            assert [a.status_code for a in answers] == [201] * len(beside), \
                [a.text for a in answers]
            assert post(small).status_code == 201
            assert stored() == len(beside) + 1 + (want == 201)


def test_a_parquet_footer_that_lies_about_its_values_is_stopped_by_the_decode_budget(tmp_path):
    """A footer forged to claim 2 state values a row (what a 2-D library takes) over
    pages that hold 100 passes every footer check, and Arrow decodes all 2,000,000
    values; the memory-capped decode refuses it (413) instead of decoding it in the
    service (where it became a 422 only after some 100 MB of Python floats)."""
    import io

    import pyarrow.parquet as pq
    from fastapi.testclient import TestClient
    from crowdskill.demonstrations.formats import parquet_footer
    from crowdskill.service.app import create_app
    from forged_parquet import forged_parquet
    raw = forged_parquet(rows=20_000, width=100, claim=2)
    columns, rows = parquet_footer(io.BytesIO(raw))
    assert rows == 20_000 and columns["observation.state"][0] == 40_000 and len(raw) < 2 ** 20
    decoded = pq.read_table(io.BytesIO(raw)).column("observation.state").combine_chunks()
    assert len(decoded.flatten()) == 2_000_000  # the lie: Arrow reads what the pages hold
    # within the default budget it decodes, and the decoding process checks the
    # library's dimensions itself: only the rejection comes back, not the 2M values
    for budget, want in ((16 * 2 ** 20, 413), (None, 422)):
        data = tmp_path / str(budget)
        data.mkdir()
        _block_library(data).close()
        head = H(add_mentor(data, "ann"), **{"Content-Type": "application/vnd.apache.parquet"})
        app = create_app(data, **({} if budget is None else {"decode_budget": budget}))
        with TestClient(app) as client:
            r = client.post("/v1/demonstrations", params={"library": "block"}, content=raw,
                            headers=head)
        assert r.status_code == want, r.text
        assert ("needs more than the budget" in r.text if want == 413
                else r.json()["detail"]["field"] == "states"), r.text


def test_a_parquet_upload_is_sized_by_its_values_before_decoding(server, tmp_path):
    """Small files that would decode to gigabytes are refused (413) from the footer's
    counts before anything is decoded: 20,000 rows (within the point limit) whose state
    lists hold 1,000 values each, and a text column whose dictionary holds 5,000
    distinct 10 kB strings. Columns the service does not read are neither counted nor
    decoded (an unused string column repeating 100 kB, and a wide list column whose name
    has dots, as LeRobot's ``observation.environment_state``); text read per episode
    is one copy, not one a row."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from crowdskill.demonstrations.formats import parquet_footer, read_parquet
    s, tok = server
    c = httpx.Client(base_url=s.url, timeout=30)
    n = 20_000

    def lists(width, value=0.5):
        return pa.ListArray.from_arrays(np.arange(n + 1) * width, np.full(n * width, value))

    def repeated(*texts):  # as the file stores it: each string once
        return pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), list(texts))

    def post(name, **columns):
        cols = {"observation.state": lists(2), "action": lists(1, 0.0),
                "timestamp": 0.01 * np.arange(n), "episode_index": np.zeros(n, int),
                "frame_index": np.arange(n), **columns}
        pq.write_table(pa.table(cols), tmp_path / name, store_schema=False, compression="zstd")
        raw = (tmp_path / name).read_bytes()
        assert len(raw) < 1_000_000  # a small upload, well within the body limit
        return c.post("/v1/demonstrations", params={"library": "block"}, content=raw,
                      headers=H(tok["ann"], **{"Content-Type": "application/vnd.apache.parquet"}))

    r = post("wide.parquet", **{"observation.state": lists(1000)})
    assert r.status_code == 413 and "observation.state: 20000000 values" in r.text, r.text
    words = ['{"n": "%05d%s"}' % (i, "x" * 10_000) for i in range(5000)]
    r = post("dictionary.parquet", meta=repeated(*words))
    assert r.status_code == 413 and "meta:" in r.text and "bytes" in r.text, r.text
    big = '{"note": "%s"}' % ("x" * 100_000)
    r = post("unused.parquet", junk=repeated(big), meta=repeated(big),  # states out of range
             **{"observation.environment_state": lists(50), "observation.state": lists(2, 5.0)})
    assert r.status_code == 422 and "states" in r.text, r.text  # decoded, then validated
    assert parquet_footer(tmp_path / "unused.parquet")[0]["observation.environment_state"][0] \
        == 50 * n
    default = pa.default_memory_pool()
    pool = pa.proxy_memory_pool(default)  # its own high-water mark: the peak of this read
    pa.set_memory_pool(pool)
    try:
        (d,) = read_parquet(tmp_path / "unused.parquet")
    finally:
        pa.set_memory_pool(default)
    assert len(d) == n and d.meta["note"] == "x" * 100_000
    # the decoded columns are freed on return, so what counts is the peak, not what is
    # left: each text column whole is 20,000 copies of 100 kB, 2 GB
    assert pool.max_memory() < 50e6, pool.max_memory()


def _asgi_post(app, path, headers, chunk, chunks):
    """POST through the ASGI app with a chunked body; returns (status, body messages the
    app pulled)."""
    import asyncio
    pulled, status = [0], []

    async def receive():
        pulled[0] += 1
        return {"type": "http.request", "body": chunk, "more_body": pulled[0] < chunks}

    async def send(msg):
        if msg["type"] == "http.response.start":
            status.append(msg["status"])

    path, _, query = path.partition("?")
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": "POST", "scheme": "http", "path": path, "raw_path": path.encode(),
             "query_string": query.encode(), "root_path": "", "server": ("test", 80),
             "client": ("test", 1), "headers": [(k.lower().encode(), v.encode())
                                                for k, v in headers.items()]}
    asyncio.run(app(scope, receive, send))
    return status[0], pulled[0]


def test_a_chunked_body_is_refused_as_it_streams(tmp_path):
    """No Content-Length to check: the body is counted as it arrives, and refused once
    past the limit, not buffered whole first."""
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok = add_mentor(tmp_path, "ann")
    app = create_app(tmp_path, max_body=2 ** 20)
    status, pulled = _asgi_post(app, "/v1/demonstrations?library=block",
                                {"Authorization": f"Bearer {tok}",
                                 "Content-Type": "application/json",
                                 "Transfer-Encoding": "chunked"}, b"x" * 2 ** 18, 256)
    assert status == 413
    assert pulled <= 6  # 1 MiB in 256 KiB chunks, not the whole 64 MiB


def test_a_full_writer_queue_answers_503_with_retry_after():
    from crowdskill.service.writer import Busy, Writer
    gate, taken = threading.Event(), threading.Event()
    w = Writer(lib=None, max_queue=2)
    first = w.submit(lambda lib: (taken.set(), gate.wait(10))[1])  # the writer is busy
    assert taken.wait(10)
    queued = [w.submit(lambda lib: 1) for _ in range(2)]
    with pytest.raises(Busy) as e:
        w.submit(lambda lib: 1)
    assert e.value.status_code == 503 and e.value.headers["Retry-After"] == "1"
    gate.set()
    assert first.result(10) and [f.result(10) for f in queued] == [1, 1]


def test_an_upload_to_a_library_whose_writer_queue_is_full_is_a_503_over_http(tmp_path):
    """Through the app: with the library's writer busy and its queue full, an upload
    is answered 503 with Retry-After (not held open, not a 500), and is not stored;
    once the queue drains the same upload is stored."""
    from fastapi.testclient import TestClient
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok = add_mentor(tmp_path, "ann")
    gate, taken = threading.Event(), threading.Event()
    with TestClient(create_app(tmp_path)) as client:
        stats = lambda: client.get("/v1/libraries/block", headers=H(tok)).json()
        assert stats()["demonstrations"] == 0
        w = client.app.state.libraries.get("block").writer
        first = w.submit(lambda lib: (taken.set(), gate.wait(30))[1])
        assert taken.wait(10)
        queued = [w.submit(lambda lib: 1) for _ in range(w.q.maxsize)]
        try:
            r = client.post("/v1/demonstrations", params={"library": "block"},
                            json=demo_json(1), headers=H(tok))
        finally:
            gate.set()
        assert r.status_code == 503 and r.headers["Retry-After"] == "1", r.text
        assert first.result(10) and [f.result(10) for f in queued] == [1] * len(queued)
        assert stats()["demonstrations"] == 0
        r = client.post("/v1/demonstrations", params={"library": "block"},
                        json=demo_json(1), headers=H(tok))
        assert r.status_code == 201 and stats()["demonstrations"] == 1, r.text


def test_a_stopped_app_closes_its_libraries_so_the_next_one_opens_them(tmp_path):
    """At shutdown every library the app opened is closed: its queued writes are
    stored and its write lock released, so a second app on the same folder (in this
    process, as a restarted server would be) opens it instead of answering 409."""
    from fastapi.testclient import TestClient
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok = add_mentor(tmp_path, "ann")
    with TestClient(create_app(tmp_path)) as client:
        r = client.post("/v1/demonstrations", params={"library": "block"},
                        json=demo_json(1), headers=H(tok))
        assert r.status_code == 201, r.text
        libs = client.app.state.libraries
    assert libs.open == {}
    with TestClient(create_app(tmp_path)) as client:
        r = client.get("/v1/libraries/block", headers=H(tok))
        assert r.status_code == 200 and r.json()["demonstrations"] == 1, r.text
        r = client.post("/v1/demonstrations", params={"library": "block"},
                        json=demo_json(2), headers=H(tok))
        assert r.status_code == 201, r.text


class _Closing:
    """The library a writer closes last: records what was written, and when it closed."""

    def __init__(self):
        self.written, self.closed_after = [], None

    def close(self):
        self.closed_after = list(self.written)


def test_a_closing_writer_finishes_its_queue_then_closes_and_refuses_more():
    from crowdskill.service.writer import Closed, Writer
    lib, gate, taken = _Closing(), threading.Event(), threading.Event()
    w = Writer(lib)
    first = w.submit(lambda lib: (taken.set(), gate.wait(10), lib.written.append(0))[1])
    assert taken.wait(10)
    queued = [w.submit(lambda lib, i=i: lib.written.append(i) or i) for i in range(1, 6)]
    closer = threading.Thread(target=w.close)
    closer.start()
    time.sleep(0.05)
    assert closer.is_alive() and lib.closed_after is None  # waits for the queued writes
    with pytest.raises(Closed) as e:
        w.submit(lambda lib: 1)
    assert e.value.status_code == 503 and e.value.headers["Retry-After"] == "1"
    gate.set()
    closer.join(10)
    assert first.result(0) and [f.result(0) for f in queued] == [1, 2, 3, 4, 5]
    assert lib.closed_after == [0, 1, 2, 3, 4, 5]  # every queued write before the close
    with pytest.raises(Closed):
        w.read(lambda lib: 1)
    w.close()  # twice is once


def test_a_write_whose_request_was_cancelled_is_not_made_and_the_writer_goes_on():
    from crowdskill.service.writer import Writer
    lib, gate, taken = _Closing(), threading.Event(), threading.Event()
    w = Writer(lib)
    w.submit(lambda lib: (taken.set(), gate.wait(10))[1])
    assert taken.wait(10)
    cancelled = w.submit(lambda lib: lib.written.append("cancelled"))
    assert cancelled.cancel()  # as asyncio.wrap_future does when its request is cancelled
    later = w.submit(lambda lib: lib.written.append("later") or 1)
    gate.set()
    assert later.result(10) == 1 and lib.written == ["later"]
    w.close()
    assert lib.closed_after == ["later"]


def test_a_stopping_service_opens_no_library_and_closes_the_rest_past_an_error(tmp_path):
    from fastapi import HTTPException
    from crowdskill.service.libraries import Libraries
    for name in ("a", "b"):
        _block_library(tmp_path, name).close()
    libs = Libraries(tmp_path)
    a, b = libs.get("a"), libs.get("b")
    calls = []
    a.close = lambda: (calls.append("a"), 1 / 0)  # a failing snapshot write, say
    b_close = b.close
    b.close = lambda: (calls.append("b"), b_close())
    with pytest.raises(ZeroDivisionError):
        libs.close()
    assert sorted(calls) == ["a", "b"] and libs.open == {}
    for open_it in (lambda: libs.get("b"), lambda: libs.create("c", {})):
        with pytest.raises(HTTPException) as e:
            open_it()
        assert e.value.status_code == 503
    again = Libraries(tmp_path)  # b's write lock was released despite a's error
    assert again.get("b") is not None
    again.close()


def _block_library(data, name="block"):
    """An empty block library ``name`` under ``data`` (the service's layout), open for
    writing."""
    from crowdskill.library import KnowledgeLibrary
    env = BlockEnv()
    (data / "libraries").mkdir(exist_ok=True)
    return KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                            segment_points=5, path=data / "libraries" / f"{name}.sqlite")


@pytest.fixture()
def teleop_app(tmp_path):
    from fastapi.testclient import TestClient
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok = add_mentor(tmp_path, "ann")
    with TestClient(create_app(tmp_path)) as client:
        yield client, tok


def test_teleoperation_takes_its_token_in_the_first_message_not_the_url(teleop_app):
    from starlette.websockets import WebSocketDisconnect
    client, tok = teleop_app
    with client.websocket_connect(f"/v1/teleop/block?token={tok}") as ws:
        ws.send_json({"command": [0.0]})  # the URL's token is not read
        assert "token" in ws.receive_json()["error"]
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 4401
    with client.websocket_connect("/v1/teleop/block") as ws:
        ws.send_json({"token": tok})
        frame = ws.receive_json()
        assert "t" in frame and "error" not in frame


@pytest.mark.parametrize("message", ["[1, 2]", "not json", '"a string"',
                                     '{"command": ["a"]}', b"\x00binary"])
def test_a_malformed_teleoperation_message_is_answered_and_closed(teleop_app, message):
    from starlette.websockets import WebSocketDisconnect
    client, tok = teleop_app
    with client.websocket_connect("/v1/teleop/block") as ws:
        ws.send_json({"token": tok})
        ws.receive_json()
        (ws.send_bytes if isinstance(message, bytes) else ws.send_text)(message)
        assert "error" in ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 4400


def test_teleoperation_sessions_are_capped_rate_limited_and_simulated_off_the_loop(
        tmp_path, monkeypatch):
    """With one session allowed, a second is refused (4429) while the first runs; a
    token over its rate is refused (4429); the simulation is made in a worker thread,
    never on the event loop (a MuJoCo load there would stall every request)."""
    import asyncio
    from fastapi.testclient import TestClient
    from starlette.websockets import WebSocketDisconnect
    from crowdskill.service import teleop_socket
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok, other = add_mentor(tmp_path, "ann"), add_mentor(tmp_path, "bob")
    made, session_for = [], teleop_socket.session_for

    def on_a_thread(*a):
        try:
            asyncio.get_running_loop()
            made.append("on the loop")
        except RuntimeError:
            made.append("thread")
        return session_for(*a)

    monkeypatch.setattr(teleop_socket, "session_for", on_a_thread)

    def refused(ws, says):
        assert says in ws.receive_json()["error"]
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        return e.value.code

    with TestClient(create_app(tmp_path, max_teleop=1, rate_per_minute=2)) as client:
        with client.websocket_connect("/v1/teleop/block") as first:
            first.send_json({"token": tok})
            assert "t" in first.receive_json()
            with client.websocket_connect("/v1/teleop/block") as second:
                second.send_json({"token": other})
                assert refused(second, "sessions run already") == 4429
        with client.websocket_connect("/v1/teleop/block") as ws:  # ann's second this minute
            ws.send_json({"token": tok})
            assert "t" in ws.receive_json()
        with client.websocket_connect("/v1/teleop/block") as ws:  # and third: over the rate
            ws.send_json({"token": tok})
            assert refused(ws, "requests per minute") == 4429
    assert made and set(made) == {"thread"}


def test_libraries_are_opened_and_made_off_the_event_loop(tmp_path, monkeypatch):
    """An open rebuilds the index and a create makes the file: on the event loop either
    would stall every request of every library, so both run in a worker thread."""
    import asyncio
    from fastapi.testclient import TestClient
    from crowdskill.library import KnowledgeLibrary
    from crowdskill.service.app import create_app
    _block_library(tmp_path).close()
    tok, admin = add_mentor(tmp_path, "ann"), add_mentor(tmp_path, "root", admin=True)
    where = []

    def on_the_loop():
        try:
            asyncio.get_running_loop()
            return "on the loop"
        except RuntimeError:
            return "thread"

    opened, made = KnowledgeLibrary.open.__func__, KnowledgeLibrary.__init__

    def open_(cls, *a, **k):
        where.append(("open", on_the_loop()))
        return opened(cls, *a, **k)

    def init(self, *a, **k):
        where.append(("create", on_the_loop()))
        made(self, *a, **k)

    monkeypatch.setattr(KnowledgeLibrary, "open", classmethod(open_))
    monkeypatch.setattr(KnowledgeLibrary, "__init__", init)
    space = {"names": ["x", "v"], "low": [0, -1], "high": [1, 1]}
    body = {"name": "fresh", "space": space, "cell_size": 0.05,
            "controls": {"names": ["f"], "low": [-1], "high": [1]}}
    with TestClient(create_app(tmp_path)) as client:
        assert client.get("/v1/libraries/block", headers=H(tok)).status_code == 200
        r = client.post("/v1/libraries", json=body, headers=H(admin))
        assert r.status_code == 201, r.text
    assert ("open", "thread") in where and ("create", "thread") in where
    assert all(w == "thread" for _, w in where), where


def test_a_library_another_process_writes_is_a_conflict_not_a_server_error(tmp_path):
    from fastapi.testclient import TestClient
    from crowdskill.service.app import create_app
    held = _block_library(tmp_path)
    tok = add_mentor(tmp_path, "ann")
    try:
        with TestClient(create_app(tmp_path)) as client:
            r = client.get("/v1/libraries/block", headers=H(tok))
            assert r.status_code == 409 and "block" in r.text, r.text
    finally:
        held.close()


def test_a_slow_library_open_holds_up_no_other_library(tmp_path, monkeypatch):
    """Opening a library holds that library's lock only: while one open is stuck (a
    large library, a busy server), another library opens and an open one answers; two
    requests for the stuck one open it once."""
    from crowdskill.service.libraries import Libraries
    for name in ("block", "other", "third"):
        _block_library(tmp_path, name).close()
    libs = Libraries(tmp_path)
    libs.get("third")
    gate, entered, opens = threading.Event(), threading.Event(), []
    real = libs._handle

    def handle(p, lib=None):
        opens.append(Path(p).stem)
        if Path(p).stem == "block":
            entered.set()
            assert gate.wait(60)
        return real(p, lib)

    monkeypatch.setattr(libs, "_handle", handle)
    got = {}
    stuck = [threading.Thread(target=lambda i=i: got.setdefault(i, libs.get("block")))
             for i in range(2)]
    stuck[0].start()
    assert entered.wait(10)
    stuck[1].start()
    done = threading.Thread(target=lambda: got.update(other=libs.get("other"),
                                                      third=libs.get("third")))
    done.start()
    done.join(30)
    alive = done.is_alive()
    gate.set()
    for t in (*stuck, done):
        t.join(30)
    assert not alive, "another library waited for the stuck open"
    assert got[0] is got[1] and opens.count("block") == 1 and "third" not in opens


@pytest.mark.parametrize("port", ["api", "teleop"])
def test_the_server_refuses_a_websocket_message_larger_than_a_command(server, port):
    """`crowdskill serve` caps a WebSocket message at WS_MAX_BYTES (uvicorn's default,
    16 MiB, would let each session hold that much), on the API's socket and on the
    teleoperation process's: a larger one closes the socket with 1009 (message too big)
    before the app reads it."""
    import asyncio
    import websockets
    from crowdskill.service.cli import WS_MAX_BYTES
    s, tok = server
    url = (s.url if port == "api" else s.teleop_url).replace("http", "ws")

    async def send(n):
        async with websockets.connect(url + "/v1/teleop/block") as ws:
            await ws.send(json.dumps({"token": tok["ann"], "pad": "x" * n}))
            try:
                return json.loads(await ws.recv())
            except websockets.ConnectionClosed as e:
                return e.rcvd.code

    assert "t" in asyncio.run(send(100))  # a first frame of the simulation
    assert asyncio.run(send(WS_MAX_BYTES)) == 1009


def test_reads_do_not_wait_behind_the_queue_of_writes():
    """Five slow writes queued: a read asked for after them is answered while they are
    still being written (it waits at most for the write in progress), and never while a
    write is in progress."""
    from crowdskill.service.writer import Writer
    log, writing = [], threading.Event()

    def write(lib, i):
        writing.set()
        log.append(("write start", i))
        time.sleep(0.1)
        log.append(("write end", i))
        writing.clear()
        return i

    w = Writer(lib="the library", max_queue=8)
    futs = [w.submit(lambda lib, i=i: write(lib, i)) for i in range(5)]
    writing.wait(5)
    got = w.read(lambda lib: (log.append(("read", lib)), lib)[1])
    assert got == "the library"
    [f.result(10) for f in futs]
    i = log.index(("read", "the library"))
    assert i < len(log) - 2  # answered before the queue drained
    assert log[i - 1][0] == "write end"  # between two writes, not inside one


def test_the_task_registry_names_its_teleoperation_sessions_without_the_service():
    """tasks.py and service/teleop.py imported each other; the registry now names a
    task's session and the service builds it."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", (
        "import sys; from crowdskill import tasks; t = tasks.get('bottle'); "
        "t.spaces(); print(t.teleop, any(m.startswith('crowdskill.service') "
        "for m in sys.modules))")], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["crowdskill.service.teleop:BottleSession", "False"], out
    from crowdskill import tasks
    from crowdskill.service.teleop import BlockSession, session_for
    space = tasks.get("block").spaces()[0]
    assert isinstance(session_for(space, np.random.default_rng(0)), BlockSession)


def test_after_an_episode_the_page_hears_whether_the_library_now_routes_from_its_start(
        teleop_app):
    """The mentor's feedback: new cells, and whether the library finds a way to the goal
    from where the episode began: not after a few frames of standing still, yes after
    the block was driven to the mark."""
    client, tok = teleop_app

    def episode(drive):
        with client.websocket_connect("/v1/teleop/block") as ws:
            ws.send_json({"token": tok})
            for k in range(3000):
                f = ws.receive_json()
                if f.get("done"):
                    return f
                if drive is None and k >= 3:
                    ws.send_json({"stop": True})
                    continue
                err = f["goal"] - f["x"]
                ws.send_json({"command": [float(np.clip(4.0 * err - 2.0 * f["v"], -1, 1))]}
                             if drive else {"command": [0.0]})
    idle = episode(None)
    assert idle["routes_from_start"] is False and idle["outcome"] == "failure"
    done = episode(True)
    assert done["outcome"] == "success", done
    assert done["routes_from_start"] is True and done["new_cells"] > 0


def test_a_mentor_can_pause_undo_and_slow_down(teleop_app, tmp_path):
    """Assisted controls (issue 40 item 2): a pause freezes the simulation (frames go on,
    marked paused, nothing recorded); an undo of the last seconds puts the state back
    exactly where it was then and cuts the episode there; a speed scale shrinks the
    control; the stored demonstration is what remained."""
    client, tok = teleop_app
    with client.websocket_connect("/v1/teleop/block") as ws:
        ws.send_json({"token": tok})
        seen = []
        for _ in range(30):                                  # push for 30 frames
            seen.append(ws.receive_json())
            ws.send_json({"command": [1.0]})
        f = ws.receive_json()
        for _ in range(10):                                  # paused: nothing moves
            ws.send_json({"pause": True, "command": [1.0]})
            g = ws.receive_json()
            assert g["paused"] and (g["x"], g["v"], g["t"]) == (f["x"], f["v"], f["t"])
        ws.send_json({"undo": 0.2})                # 10 frames of 0.02 s back, still paused
        g = ws.receive_json()
        assert g["paused"]
        assert (g["x"], g["v"], g["t"]) == (seen[20]["x"], seen[20]["v"], seen[20]["t"])
        ws.send_json({"command": [1.0], "speed": 0.25})      # a quarter of the force
        ws.receive_json()
        ws.send_json({"stop": True})
        done = ws.receive_json()
        while not done.get("done"):
            done = ws.receive_json()
    from crowdskill.library.store import open_store
    store = open_store(str(tmp_path / "libraries" / "block.sqlite"), writer=False)
    d = store.load_demonstration(done["demo_id"], 2, 1)
    store.close()
    forces = list(d.controls[:, 0])
    assert len(forces) == 20 + 2 + 1     # 20 kept, the slow push, the stop, the last point
    assert forces[0] == forces[19] and forces[20] == pytest.approx(0.25 * forces[0])


@contextlib.contextmanager
def _served_task(tmp_path, task):
    """An app (a TestClient) with the built-in library of ``task`` and a mentor's token."""
    from fastapi.testclient import TestClient
    from crowdskill.service.app import create_app
    from crowdskill.service.cli import builtin_library
    builtin_library(tmp_path, task, None)
    tok = add_mentor(tmp_path, "ann")
    with TestClient(create_app(tmp_path)) as client:
        yield client, tok


@pytest.fixture
def bottle_app(tmp_path):
    with _served_task(tmp_path, "bottle") as served:
        yield served


def test_the_bottle_tool_follows_a_handle_that_keys_and_drags_move(bottle_app):
    """The bottle's keys move a handle and the tool follows it: held down, the handle and
    then the tool go down; released, the tool settles at the handle; a target (a drag)
    puts the handle there and the tool goes after it."""
    client, tok = bottle_app
    with client.websocket_connect("/v1/teleop/bottle") as ws:
        ws.send_json({"token": tok})
        first = ws.receive_json()
        assert "scene" in first and len(first["handle"]) == 6
        for _ in range(25):
            ws.send_json({"command": [0, 0, -1, 0, 0, 0]})
            f = ws.receive_json()
        assert f["handle"][2] < first["handle"][2] - 0.03
        for _ in range(40):
            ws.send_json({"command": [0.0] * 6})
            f = ws.receive_json()
        assert f["corner"][2] < first["corner"][2] - 0.03
        assert np.abs(np.subtract(f["corner"], f["handle"][:3])).max() < 0.005, f
        goal = np.add(f["handle"], [0.03, 0, 0, 0, 0, 0]).tolist()
        ws.send_json({"command": [0.0] * 6, "target": goal})
        g = ws.receive_json()
        # not jumped to (a flick of the wrist would be a full-force blow) but gone to
        assert f["handle"][0] < g["handle"][0] < goal[0] - 0.01
        for _ in range(40):
            ws.send_json({"command": [0.0] * 6})
            g = ws.receive_json()
        assert g["handle"] == pytest.approx(goal, abs=1e-4)
        assert g["corner"][0] > f["corner"][0] + 0.02
        ws.send_json({"stop": True})


@pytest.mark.parametrize("library, target", [("bottle", [0.0, 0.0]), ("bottle", "up"),
                                             ("bottle", [0, 0, 0.1, 0, 0, float("nan")]),
                                             ("block", [0.5])])
def test_a_target_that_is_no_pose_of_the_task_handle_is_refused(tmp_path, library, target):
    from starlette.websockets import WebSocketDisconnect
    with _served_task(tmp_path, library) as (client, tok), \
            client.websocket_connect(f"/v1/teleop/{library}") as ws:
        ws.send_json({"token": tok})
        ws.receive_json()
        ws.send_text(json.dumps({"target": target}).replace("NaN", "1e999"))
        assert "target" in ws.receive_json()["error"]
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 4400


def test_slow_motion_sends_the_frames_slower(teleop_app):
    """At a time scale of a quarter, frames come at a quarter of the rate; the
    simulated time per frame stays one control period."""
    import time
    client, tok = teleop_app

    def frames(scale, n=15):
        ws.send_json({"command": [0.0], "time_scale": scale})
        f0, t0 = ws.receive_json(), time.perf_counter()
        for _ in range(n):
            ws.send_json({"command": [0.0], "time_scale": scale})
            f = ws.receive_json()
        return (time.perf_counter() - t0) / n, (f["t"] - f0["t"]) / n

    with client.websocket_connect("/v1/teleop/block") as ws:
        ws.send_json({"token": tok})
        ws.receive_json()
        (real, dt), (slow, dt_slow) = frames(1.0), frames(0.25)
        ws.send_json({"stop": True})
    assert dt == pytest.approx(dt_slow) and slow > 2.5 * real, (real, slow)


def _drive_block(ws, token, frames=3000, stop_after=None):
    """A block episode over a teleoperation socket: to the mark and stop there (or
    ``stop_after`` frames of it); the last message."""
    ws.send(json.dumps({"token": token}))
    for k in range(frames):
        f = json.loads(ws.recv(timeout=10))
        if f.get("done") or "error" in f:
            return f
        err = f["goal"] - f["x"]
        ws.send(json.dumps({"stop": True} if k == stop_after else
                           {"command": [float(np.clip(4.0 * err - 2.0 * f["v"], -1, 1))]}))
    raise AssertionError("the episode did not end")


def test_the_teleoperation_process_stores_an_episode_through_the_api(server):
    """`crowdskill serve` runs the page's sockets in a process of their own (so that the
    API's uploads never hold up their frames), a client of the API with the mentor's own
    token: a block episode driven to the mark there lands in the library as that
    mentor's success, and the page hears that the library now routes from its start; an
    unknown token, one that could not even travel in a header, and an unknown library
    are refused as on the API's socket; the page names the process's port."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    s, tok = server
    assert s.teleop_port not in (0, s.port)
    page = httpx.get(s.url + "/teleop").text
    assert f'<meta name="teleop-port" content="{s.teleop_port}">' in page
    url = s.teleop_url.replace("http", "ws") + "/v1/teleop/"

    def mine():
        r = httpx.get(s.url + "/v1/libraries/block/demonstrations", headers=H(tok["bob"]))
        return {d["id"]: d for d in r.json()["demonstrations"]}

    before = mine()
    with connect(url + "block") as ws:
        done = _drive_block(ws, tok["bob"])
    assert done["done"] and done["outcome"] == "success", done
    assert done["routes_from_start"] is True and done["new_cells"] >= 0, done
    new = {k: v for k, v in mine().items() if k not in before}
    assert list(new) == [done["demo_id"]] and new[done["demo_id"]]["source"] == "human"
    assert new[done["demo_id"]]["outcome"] == "success"
    assert done["total_new_cells"] == sum(d["new_cells"] for d in mine().values())
    for token, library, code in (("not a token", "block", 4401),
                                 (tok["bob"] + "\r\nX-Injected: 1", "block", 4401),
                                 (tok["bob"], "no-such-library", 4404)):
        with connect(url + library) as ws:
            ws.send(json.dumps({"token": token}))
            answer = json.loads(ws.recv(timeout=10))
            assert "error" in answer and tok["bob"] not in answer["error"], answer
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=10)
            assert e.value.rcvd.code == code


def test_a_stopped_server_stores_the_episodes_of_its_open_sessions(tmp_path):
    """At a stop (SIGTERM) the teleoperation process stops first, while the API still
    listens: a session cut off by it is stored all the same; after a SIGKILL of the
    server its teleoperation process lets go of its port (the next start can have it)."""
    import socket
    from websockets.sync.client import connect
    token = add_mentor(tmp_path, "cut-off")
    srv = Server(tmp_path).start()
    try:
        with connect(srv.teleop_url.replace("http", "ws") + "/v1/teleop/block") as ws:
            ws.send(json.dumps({"token": token}))
            for _ in range(30):
                json.loads(ws.recv(timeout=10))
                ws.send(json.dumps({"command": [0.5]}))
            srv.stop()
        srv.start()
        rows = httpx.get(srv.url + "/v1/libraries/block/demonstrations",
                         headers=H(token)).json()["demonstrations"]
        assert len(rows) == 1 and rows[0]["mentor"] == "cut-off", rows
        srv.kill()
        deadline = time.time() + 10
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", srv.teleop_port), timeout=1).close()
                time.sleep(0.2)
            except OSError:
                break
        else:
            raise AssertionError("the teleoperation process outlived its killed server")
    finally:
        srv.stop()


def test_the_teleoperation_process_refuses_for_an_api_that_does_not_answer(tmp_path):
    """With the API down, a session is refused 4503 (not a dropped socket); a token that
    cannot travel in a header is refused 4401 without a request; the page of a server
    without the process (``--teleop-port 0``) connects to its own origin."""
    from fastapi.testclient import TestClient
    from starlette.websockets import WebSocketDisconnect
    from crowdskill.service.app import create_app
    from crowdskill.service.teleop_app import create_teleop_app
    from crowdskill.service.testing import free_port
    with TestClient(create_teleop_app(f"http://127.0.0.1:{free_port()}")) as client:
        for token, code in (("a-token", 4503), ("a\ntoken", 4401)):
            with client.websocket_connect("/v1/teleop/block") as ws:
                ws.send_json({"token": token})
                assert "error" in ws.receive_json()
                with pytest.raises(WebSocketDisconnect) as e:
                    ws.receive_json()
                assert e.value.code == code
    with TestClient(create_app(tmp_path)) as client:
        assert '<meta name="teleop-port" content="">' in client.get("/teleop").text


def test_serve_says_so_when_the_teleoperation_port_is_taken(tmp_path):
    """A taken teleoperation port is not a server without its page's sockets: `serve`
    exits, naming the port and the way out."""
    import socket
    import subprocess
    import sys
    from crowdskill.service.testing import free_port
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "crowdskill.cli", "serve", "--data",
                            str(tmp_path), "--port", str(free_port()), "--teleop-port",
                            str(port)], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and f"port {port} is taken" in r.stderr, r.stderr[-2000:]


def test_a_route_request_may_name_the_task_goal(server, bottle_app):
    """``"goal": "task"`` is the goal of the registered task with the library's states
    (the bottle's has a predicate no request can carry); on a task without one (the
    block's goal is set per episode) it is refused, naming the goal."""
    s, tok = server
    r = httpx.post(s.url + "/v1/libraries/block/route", headers=H(tok["ann"]),
                   json={"start": [0.2, 0.0], "goal": "task"})
    assert r.status_code == 422 and "task" in r.json()["detail"], r.text
    stats = httpx.get(s.url + "/v1/libraries/block", headers=H(tok["ann"])).json()
    assert stats["space"]["names"] == ["x", "v"] and stats["controls"]["names"] == ["F"]
    client, btok = bottle_app
    from crowdskill.envs.bottle import BottlePuzzleEnv
    env = BottlePuzzleEnv()
    start, _ = env.reset(seed=0)
    r = client.post("/v1/libraries/bottle/route", headers=H(btok),
                    json={"start": start.tolist(), "goal": "task"})
    assert r.status_code == 404 and "leg" in r.json()["detail"], r.text  # no route yet


def test_a_start_number_gives_every_mentor_the_same_start(teleop_app):
    """The first message's ``seed`` draws the start (a study's mentors all begin alike;
    another number, another start); one that is not a whole number from 0 is refused
    (4400)."""
    from starlette.websockets import WebSocketDisconnect
    client, tok = teleop_app

    def first_frame(seed):
        with client.websocket_connect("/v1/teleop/block") as ws:
            ws.send_json({"token": tok, "seed": seed})
            f = ws.receive_json()
            if "error" not in f:
                ws.send_json({"stop": True})
                return f["x"], f["goal"]
            with pytest.raises(WebSocketDisconnect) as e:
                ws.receive_json()
            return e.value.code

    assert first_frame(3) == first_frame(3) != first_frame(4)
    for bad in (-1, 1.5, "3", True, 2 ** 64):
        assert first_frame(bad) == 4400, bad
