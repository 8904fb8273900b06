"""The front door under hostile input (issue 40, item 6): each case answered 4xx, never
5xx, nothing lost, and one client cannot hold the others up. Each test fails without its
fix (they were found by probing the service on loopback)."""
import json
import socket
import threading
import time

import httpx
import pytest

from crowdskill.service.testing import Server, add_mentor
from test_service import H, demo_json


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    data = tmp_path_factory.mktemp("hostile")
    tok = add_mentor(data, "ann")
    with Server(data) as s:
        yield s, tok, data


def _client(s):
    return httpx.Client(base_url=s.url, timeout=60)


def test_json_nested_too_deep_is_400_not_500(served):
    s, tok, _ = served
    deep = "[" * 100_000 + "]" * 100_000
    c = _client(s)
    for path, params in (("/v1/demonstrations", {"library": "block"}),
                         ("/v1/libraries/block/route", {})):
        r = c.post(path, params=params, content=deep,
                   headers=H(tok, **{"Content-Type": "application/json"}))
        assert r.status_code == 400 and "RecursionError" in r.text, (path, r.status_code)
    # deep metadata parses, and is refused by name; a large body in a worker process too
    for pad in ("", " " * 300_000):
        big = json.dumps({**demo_json(1), "meta": {"a": json.loads("[" * 900 + "]" * 900)}})
        r = c.post("/v1/demonstrations", params={"library": "block"}, content=big + pad,
                   headers=H(tok, **{"Content-Type": "application/json"}))
        assert r.status_code == 422 and "meta" in r.text, r.text


def test_names_that_are_not_a_list_goals_that_are_not_regions_and_huge_ids_are_4xx(served):
    s, tok, _ = served
    c = _client(s)
    for bad in (5, "xv", {"x": 0}):
        r = c.post("/v1/demonstrations", params={"library": "block"},
                   json=demo_json(2, state_names=bad), headers=H(tok))
        assert r.status_code == 422 and "state_names" in r.text, (bad, r.text)
    d = demo_json(2)
    for goal in ({"region": 5}, {"region": [1, 2]}, {"nope": 1}):
        r = c.post("/v1/libraries/block/route", headers=H(tok),
                   json={"start": d["states"][0], "goal": goal})
        assert r.status_code == 422, (goal, r.text)
    assert c.post("/v1/libraries/block/route", headers=H(tok), json=[1]).status_code == 422
    for i in ("99999999999999999999999", "-1", "0"):
        r = c.get(f"/v1/demonstrations/{i}", params={"library": "block"}, headers=H(tok))
        assert r.status_code in (404, 422), (i, r.text)
        r = c.delete(f"/v1/libraries/block/demonstrations/{i}", headers=H(tok))
        assert r.status_code in (404, 422), (i, r.text)


def test_a_reused_idempotency_key_with_another_body_is_a_conflict(served):
    s, tok, _ = served
    c = _client(s)
    key = {"Idempotency-Key": "k-409"}
    first = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(3),
                   headers=H(tok, **key))
    assert first.status_code == 201
    same = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(3),
                  headers=H(tok, **key))
    assert same.json()["duplicate"] and same.json()["id"] == first.json()["id"]
    other = c.post("/v1/demonstrations", params={"library": "block"}, json=demo_json(4),
                   headers=H(tok, **key))
    assert other.status_code == 409 and str(first.json()["id"]) in other.text


def test_the_token_needs_its_scheme_in_any_case_and_the_schema_a_token(served):
    s, tok, _ = served
    c = _client(s)
    stats = "/v1/libraries/block"
    assert c.get(stats, headers={"Authorization": tok}).status_code == 401
    assert c.get(stats, headers={"Authorization": f"bearer {tok}"}).status_code == 200
    assert c.get(stats, headers={"Authorization": f"BEARER  {tok}"}).status_code == 200
    for path in ("/openapi.json", "/docs", "/redoc"):
        assert c.get(path).status_code == 404, path
    assert c.get("/v1/openapi.json").status_code == 401
    spec = c.get("/v1/openapi.json", headers=H(tok)).json()
    assert "/v1/demonstrations" in spec["paths"]
    assert c.get("/v1/health").json() == {"ok": True}


def test_a_library_name_with_a_trailing_newline_is_refused():
    from crowdskill.library.store_postgres import NAME
    assert NAME.match("block") and not NAME.match("block\n") and not NAME.match("a/b")


def test_a_revoked_token_is_refused(served):
    import subprocess
    import sys
    s, _, data = served
    t = add_mentor(data, "carol")
    c = _client(s)
    assert c.get("/v1/libraries/block", headers=H(t)).status_code == 200
    r = subprocess.run([sys.executable, "-m", "crowdskill.cli", "mentor", "revoke", "carol",
                        "--data", str(data)], capture_output=True, text=True)
    assert r.returncode == 0 and "revoked 1" in r.stdout, r.stderr
    assert c.get("/v1/libraries/block", headers=H(t)).status_code == 401
    r = subprocess.run([sys.executable, "-m", "crowdskill.cli", "mentor", "revoke", "carol",
                        "--data", str(data)], capture_output=True, text=True)
    assert r.returncode == 2 and "has no token" in r.stderr


def test_a_body_that_never_arrives_does_not_hold_its_connection(tmp_path, monkeypatch):
    from fastapi.testclient import TestClient  # noqa: F401 (the app's imports)
    from crowdskill.service import app as app_module
    monkeypatch.setattr(app_module, "BODY_SECONDS", 1.0)
    import uvicorn
    tok = add_mentor(tmp_path, "ann")
    from crowdskill.service.cli import builtin_library
    builtin_library(tmp_path, "block")
    app = app_module.create_app(tmp_path)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="error"))
    th = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    th.start()
    try:
        deadline = time.time() + 30
        while not server.started and time.time() < deadline:
            time.sleep(0.05)
        conn = socket.create_connection(("127.0.0.1", port))
        conn.sendall(f"POST /v1/demonstrations?library=block HTTP/1.1\r\nHost: x\r\n"
                     f"Authorization: Bearer {tok}\r\nContent-Type: application/json\r\n"
                     f"Content-Length: 1000\r\n\r\n{{".encode())   # then nothing
        conn.settimeout(10)
        t0 = time.time()
        reply = conn.recv(4096).decode()
        assert " 408 " in reply.splitlines()[0] and time.time() - t0 < 8, reply[:200]
        conn.close()
        # nor does one that trickles in, a byte now and then: the deadline is the body's
        conn = socket.create_connection(("127.0.0.1", port))
        conn.sendall(f"POST /v1/demonstrations?library=block HTTP/1.1\r\nHost: x\r\n"
                     f"Authorization: Bearer {tok}\r\nContent-Type: application/json\r\n"
                     f"Content-Length: 1000\r\n\r\n{{".encode())
        conn.settimeout(0.3)
        t0, reply = time.time(), ""
        while not reply and time.time() - t0 < 8:
            try:
                reply = conn.recv(4096).decode()
            except socket.timeout:
                conn.sendall(b" ")
        assert reply and " 408 " in reply.splitlines()[0], reply[:200]
        conn.close()
    finally:
        server.should_exit = True
        th.join(10)


def test_a_token_spelt_with_more_spaces_draws_on_the_same_bucket(tmp_path):
    from crowdskill.service.testing import Server
    tok = add_mentor(tmp_path, "ann")
    with Server(tmp_path, rate_per_minute=4) as s:
        c = _client(s)
        codes = [c.get("/v1/libraries/block", headers={"Authorization": a}).status_code
                 for a in (f"Bearer {tok}", f"Bearer  {tok}", f"bearer {tok}",
                           f"Bearer   {tok}", f"BEARER {tok}", f"Bearer    {tok}")]
    assert codes[:4] == [200] * 4 and set(codes[4:]) == {429}, codes


def test_a_dead_parsing_worker_is_replaced(tmp_path):
    """A large JSON body is parsed in a worker process; when a worker dies (killed, out
    of memory) the request answers 503, not 500, and the next one gets a new pool."""
    import multiprocessing
    from fastapi.testclient import TestClient
    from crowdskill.service import app as app_module
    from crowdskill.service.cli import builtin_library
    tok = add_mentor(tmp_path, "ann")
    builtin_library(tmp_path, "block")
    big = json.dumps({**demo_json(3), "meta": {"pad": "x" * 300_000}})
    post = lambda c: c.post("/v1/demonstrations", params={"library": "block"}, content=big,
                            headers=H(tok, **{"Content-Type": "application/json"}))
    with TestClient(app_module.create_app(tmp_path)) as c:
        assert post(c).status_code == 201
        workers = multiprocessing.active_children()
        assert workers
        for w in workers:
            w.kill()
            w.join(10)
        codes = [post(c).status_code]
        codes.append(post(c).status_code)
    assert codes in ([503, 201], [201, 201]), codes   # [201, 201]: the kill was seen first
    assert 500 not in codes


def test_a_large_json_upload_does_not_stall_the_other_clients(served):
    """An 8 MiB JSON body is parsed in a worker process: small requests beside it are
    answered meanwhile (on the event loop it held every client for about 2 s)."""
    from crowdskill.bench.service_cmd import large_body
    s, tok, _ = served
    big = large_body()  # 20,000 points, just under 8 MiB: the benchmark's
    assert len(big) > 7 * 2 ** 20
    done, waits = threading.Event(), []

    def upload():
        with _client(s) as c:
            c.post("/v1/demonstrations", params={"library": "block"}, content=big,
                   headers=H(tok, **{"Content-Type": "application/json"}))
        done.set()

    c = _client(s)
    c.get("/v1/libraries/block", headers=H(tok))   # warm
    # the worker pool starts with the first large body: start it before measuring
    c.post("/v1/demonstrations", params={"library": "block"},
           content=json.dumps({**demo_json(4), "meta": {"pad": "x" * 300_000}}),
           headers=H(tok, **{"Content-Type": "application/json"}))
    th = threading.Thread(target=upload)
    th.start()
    while not done.is_set():
        t0 = time.perf_counter()
        c.get("/v1/health")
        waits.append(time.perf_counter() - t0)
    th.join()
    # on the event loop the parse held every client for about 2 s; in a worker the
    # others wait for a share of the 2 cores at most (a generous bound for a loaded CI)
    assert len(waits) >= 3 and max(waits) < 1.0, (len(waits), max(waits))
