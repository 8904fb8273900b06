"""The store suite: the same tests on every engine, the embedded SQLite file and
PostgreSQL. The PostgreSQL cases need a server: ``CROWDSKILL_TEST_POSTGRES=URL`` (CI
starts a throw-away cluster, ``.ci/postgres.sh``, and sets
``CROWDSKILL_REQUIRE_POSTGRES=1`` so that they cannot be skipped there)."""
import json
import multiprocessing as mp
import os
import signal
import time
import uuid

import numpy as np
import pytest

from crowdskill.library import KnowledgeLibrary
from crowdskill.library.store import LibraryLocked, open_store

from test_library import block_demos, new_library

PG = os.environ.get("CROWDSKILL_TEST_POSTGRES")


@pytest.fixture(params=["sqlite", "postgresql"])
def where(request, tmp_path):
    """``where(name)``: a fresh location of the engine for a library called name."""
    if request.param == "postgresql":
        if not PG:
            if os.environ.get("CROWDSKILL_REQUIRE_POSTGRES"):
                pytest.fail("CROWDSKILL_TEST_POSTGRES is not set")
            pytest.skip("no PostgreSQL server (set CROWDSKILL_TEST_POSTGRES)")
        from crowdskill.library.store_postgres import location
        run = uuid.uuid4().hex[:8]
        return lambda name: location(PG, f"{name}_{run}")
    return lambda name: str(tmp_path / f"{name}.sqlite")


def test_persistence_round_trip(where):
    p = where("lib")
    lib = new_library(p)
    demos = block_demos(6)
    for d in demos[:4]:
        lib.add(d)
    s1 = lib.stats()
    r1 = lib.route(demos[0].states[0], demos[0].states[-1])
    lib.close()
    lib2 = KnowledgeLibrary.open(p)
    keys = ("cells", "edges", "segments", "demonstrations", "bytes", "log_bytes")
    assert {k: lib2.stats()[k] for k in keys} == {k: s1[k] for k in keys}
    assert lib2.stats()["file_bytes"] > 0
    r2 = lib2.route(demos[0].states[0], demos[0].states[-1])
    assert r2.cells == r1.cells and r2.segments == r1.segments
    np.testing.assert_array_equal(lib2.demonstration(2).states, demos[1].states)
    lib2.add(demos[4])  # continues
    n2 = lib2.n_cells
    lib2.close()
    _write_snapshot(p, None)  # no snapshot: rebuilt from the stored cells
    lib3 = KnowledgeLibrary.open(p)
    assert lib3.n_cells == n2
    assert lib3.route(demos[0].states[0], demos[0].states[-1]).cells == r1.cells
    lib3.close()
    with pytest.raises(FileExistsError):
        new_library(p)


def test_idempotency_key_adds_once(where):
    lib = new_library(where("l"))
    d = block_demos(1)[0]
    a = lib.add(d, idempotency_key="k1")
    b = lib.add(d, idempotency_key="k1")
    assert b.duplicate and b.demo_id == a.demo_id
    assert lib.stats()["demonstrations"] == 1
    lib.close()


def test_delete_travels_to_the_store(where):
    p = where("del")
    lib = new_library(p)
    demos = block_demos(3)
    ids = [lib.add(d).demo_id for d in demos]
    lib.delete_demonstration(ids[1])
    segs = lib.stats()["segments"]
    lib.close()
    lib = KnowledgeLibrary.open(p)
    assert [d["id"] for d in lib.demonstrations()] == [ids[0], ids[2]]
    assert lib.stats()["segments"] == segs
    lib.close()


def test_a_failed_add_leaves_the_store_as_it_was(where, monkeypatch):
    """A failure at the transaction's last write (the edge counters, after the
    demonstration, its cells and its segments are written) rolls all of it back."""
    from crowdskill.library import store

    def boom(self, rows):
        raise RuntimeError("disk gone")
    p = where("fail")
    lib = new_library(p)
    lib.add(block_demos(1)[0])
    before = lib.stats()
    monkeypatch.setattr(store.SQLStore, "put_edges", boom)
    with pytest.raises(RuntimeError, match="disk gone"):
        lib.add(block_demos(1, seed=3)[0])
    monkeypatch.undo()
    lib.close()
    lib = KnowledgeLibrary.open(p)
    keys = ("cells", "segments", "demonstrations", "log_bytes")
    assert {k: lib.stats()[k] for k in keys} == {k: before[k] for k in keys}
    lib.close()


def _add_forever(path, acked):
    lib = KnowledgeLibrary.open(path)
    for i, d in enumerate(block_demos(1000, seed=5)):
        r = lib.add(d, idempotency_key=f"d{i}")
        acked.put(r.demo_id)


def test_sigkill_while_adding_loses_nothing_acknowledged(where):
    p = where("crash")
    lib = new_library(p)
    lib.add(block_demos(1)[0])
    lib.close()
    ctx = mp.get_context("spawn")
    acked = ctx.Queue()
    proc = ctx.Process(target=_add_forever, args=(p, acked))
    proc.start()
    got = []
    deadline = time.time() + 120
    while len(got) < 25 and time.time() < deadline:
        try:
            got.append(acked.get(timeout=1))
        except Exception:
            pass
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    while not acked.empty():
        got.append(acked.get())
    assert len(got) >= 25
    lib = None
    for _ in range(50):  # PostgreSQL notices the dead session's lock within moments
        try:
            lib = KnowledgeLibrary.open(p)
            break
        except LibraryLocked:
            time.sleep(0.1)
    ids = [d["id"] for d in lib.demonstrations()]
    assert set(got) <= set(ids)
    # nothing half-written: every segment's cells exist, every logged row is whole
    n = lib.n_cells
    for s in lib.segments():
        assert 0 <= s.src < n and 0 <= s.dst < n
    assert lib._store.demonstration_ids(include_deleted=True) == ids
    d = block_demos(1, seed=9)[0]
    lib.add(d)
    assert lib.route(d.states[0], d.states[-1]).cells
    lib.close()


def test_a_library_open_in_one_place_cannot_be_opened_for_writing_in_another(where):
    p = where("l")
    lib = new_library(p)
    lib.add(block_demos(1)[0])
    with pytest.raises(LibraryLocked, match="one process writes a library"):
        KnowledgeLibrary.open(p)  # another file or session: the same as another process
    lib.close()
    again = KnowledgeLibrary.open(p)  # released on close (and on a kill)
    assert again.stats()["demonstrations"] == 1
    again.close()


def _read_snapshot(p):
    s = open_store(p)
    try:
        src = s.snapshot()
        with np.load(src) as z:
            return {k: z[k].copy() for k in z.files}
    finally:
        s.close()


def _write_snapshot(p, arrs):
    """Replace (or, with None, remove) a library's index snapshot, behind its back."""
    s = open_store(p)
    try:
        if hasattr(s, "schema_name"):
            if arrs is None:
                s.db.execute("DELETE FROM index_snapshot")
            else:
                import io
                buf = io.BytesIO()
                np.savez(buf, **arrs)
                s.db.execute("UPDATE index_snapshot SET data = %s", (buf.getvalue(),))
        elif arrs is None:
            os.remove(p + ".index.npz")
        else:
            with open(p + ".index.npz", "wb") as f:
                np.savez(f, **arrs)
    finally:
        s.close()


@pytest.mark.parametrize("damage", ["header without cells", "neighbour id out of range",
                                    "upper-level id out of range"])
def test_a_corrupt_index_snapshot_is_rebuilt_from_the_store(where, damage):
    p = where("l")
    lib = new_library(p)
    demos = block_demos(6)
    for d in demos:
        lib.add(d)
    n, r1 = lib.n_cells, lib.route(demos[0].states[0], demos[0].states[-1]).cells
    lib.close()
    arrs = _read_snapshot(p)
    if damage == "header without cells":
        h = json.loads(bytes(arrs["header"]).decode())
        del h["cells"]
        arrs["header"] = np.frombuffer(json.dumps(h).encode(), np.uint8)
    elif damage == "neighbour id out of range":
        arrs["dg"][0, 0] = max(arrs["dg"][0, 0], 1)
        arrs["dg"][0, 1] = 10 ** 6
    else:
        arrs["up"][0, :2] = [1, -5]  # one member, cell -5
    _write_snapshot(p, arrs)
    lib = KnowledgeLibrary.open(p)
    assert lib.n_cells == n
    assert lib.route(demos[0].states[0], demos[0].states[-1]).cells == r1
    lib.close()


def test_the_service_and_the_library_commands_on_each_engine(where, tmp_path):
    """``serve --store``: tokens and libraries on the server; an upload lands once,
    ``library stats --store`` reads it back after the server stops. On PostgreSQL the
    server only logs uploads (answered ``queued``) and a ``crowdskill build`` process
    builds them; ``GET /v1/demonstrations/ID`` says when."""
    import contextlib
    import subprocess
    import sys

    import httpx

    from crowdskill.service.testing import Builder, Server, add_mentor, wait_built
    from test_service import H, demo_json
    store = PG if where("x").startswith("postgresql") else None
    data = tmp_path / "svc"
    tok = add_mentor(data, "ann", store=store)
    name = "block"
    key = uuid.uuid4().hex  # the server may outlive one test run: a fresh upload

    def count(c):
        r = c.get("/v1/libraries/block", headers=H(tok))
        return r.json()["demonstrations"] if r.status_code == 200 else None

    with Server(data, store=store) as s, (
            Builder(store, name) if store else contextlib.nullcontext()):
        c = httpx.Client(base_url=s.url, timeout=30)
        deadline = time.time() + 30
        while (before := count(c)) is None and time.time() < deadline:
            time.sleep(0.2)  # the builder publishes its first snapshot
        answers = []
        for _ in range(2):
            r = c.post("/v1/demonstrations", params={"library": name}, json=demo_json(31),
                       headers=H(tok, **{"Idempotency-Key": key}))
            assert r.status_code == 201, r.text
            answers.append(r.json())
        assert [a["duplicate"] for a in answers] == [False, True]
        assert answers[0]["queued"] == bool(store)
        assert answers[0]["id"] == answers[1]["id"]
        built = wait_built(c, answers[0]["id"], name, H(tok))
        assert isinstance(built["new_cells"], int) and not built["deleted"]
        deadline = time.time() + 30
        while (after := count(c)) != before + 1 and time.time() < deadline:
            time.sleep(0.2)  # readers see the builder's next snapshot
        assert after == before + 1
    args = (["--store", store, "block"] if store else
            [str(data / "libraries" / "block.sqlite")])
    out = subprocess.run([sys.executable, "-m", "crowdskill.cli", "library", "stats", "--json",
                          *args],
                         capture_output=True, text=True, check=True).stdout
    assert json.loads(out)["demonstrations"] == after


def test_every_library_name_is_its_own_library(where):
    """Case and "-" are kept: "Arm-1" and "arm_1" are two libraries on every engine (an
    unquoted PostgreSQL schema would fold the case; a "-" -> "_" rule would merge them)."""
    from crowdskill.library.store import store_exists
    a, b = where("Arm-1"), where("arm_1")
    new_library(a).close()
    assert store_exists(a) and not store_exists(b)
    lib = KnowledgeLibrary.open(a)
    lib.close()
    new_library(b).close()
    assert store_exists(b)


def _drop_connection(store):
    """The server ends this store's session, as a restart or an idle timeout would."""
    import psycopg
    with psycopg.connect(store.conninfo, autocommit=True) as admin:
        admin.execute("SELECT pg_terminate_backend(%s)", (store.db.info.backend_pid,))


def test_a_dropped_postgres_connection_is_made_again_for_a_reader(where):
    """The statement that meets a dead connection fails; the next one runs on a new
    session; a transaction cut off midway leaves nothing behind (its rest never runs in
    the new session, even where the caller goes on after the first error)."""
    p = where("drop")
    if not p.startswith("postgresql"):
        pytest.skip("SQLite has no connection to lose")
    import psycopg
    lib = new_library(p)
    lib.add(block_demos(1)[0])
    lib.close()
    reader = open_store(p, writer=False)
    _drop_connection(reader)
    with pytest.raises(psycopg.OperationalError):
        reader.get("params")
    assert reader.get("params")["segment_points"] == lib.segment_points
    assert reader.count_built() == 1
    with pytest.raises(psycopg.OperationalError):
        with reader.transaction():
            reader.append_log("delete", 1, applied=True)
            _drop_connection(reader)
            with pytest.raises(psycopg.OperationalError):
                reader.append_log("delete", 2, applied=True)
            reader.append_log("delete", 3, applied=True)
    assert [e for e in reader.log_entries() if e[1] == "delete"] == []
    reader.close()


def test_a_writer_that_lost_its_connection_stops_and_writes_nothing(where):
    """Its lock went with the session and another writer may take it: the lost writer
    raises at every later call, and the other writer works on."""
    p = where("taken")
    if not p.startswith("postgresql"):
        pytest.skip("SQLite has no connection to lose")
    import psycopg
    lib = new_library(p)
    demos = block_demos(3)
    lib.add(demos[0])
    _drop_connection(lib._store)
    with pytest.raises((psycopg.OperationalError, LibraryLocked)):
        lib.add(demos[1])  # met the dead connection: failed, nothing written
    for _ in range(2):
        with pytest.raises(LibraryLocked, match="lost its connection"):
            lib.add(demos[1])
    other = KnowledgeLibrary.open(p)  # the lock went with the dropped session
    assert other.stats()["demonstrations"] == 1
    other.add(demos[2])
    with pytest.raises(LibraryLocked, match="lost its connection"):
        lib.stats()
    with pytest.raises(LibraryLocked):
        lib.close()  # its index snapshot cannot be written; the connection is closed
    assert other.stats()["demonstrations"] == 2
    other.close()
