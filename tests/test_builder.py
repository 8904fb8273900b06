"""Ingest apart from building: ingest processes append to the log, one builder applies
it in an order it can trust and publishes snapshots; on every engine (the PostgreSQL
cases need CROWDSKILL_TEST_POSTGRES, as in test_store)."""
import sqlite3
import threading
import time
import uuid

import numpy as np
import pytest

from crowdskill.demonstrations import DemonstrationError
from crowdskill.library import KnowledgeLibrary
from crowdskill.library.builder import LibraryBuilder, LogWriter, differences, replay
from crowdskill.library.snapshot import ReadOnly
from crowdskill.library.store import open_store

from test_library import block_demos, new_library
from test_store import where  # noqa: F401  (the engine fixture)


def _ingested(p, demos, delete=()):
    new_library(p).close()
    w = LogWriter(p, refresh_seconds=0)
    ids = [w.append(d, idempotency_key=f"k{i}")[0] for i, d in enumerate(demos)]
    for i in delete:
        assert w.delete(ids[i])
    return w, ids


def test_the_builder_applies_the_log_and_its_snapshot_equals_a_replay(where):
    p = where("b")
    demos = block_demos(8)
    w, ids = _ingested(p, demos, delete=[2])
    assert w.append(demos[0], idempotency_key="k0") == (ids[0], True)
    assert w.status(ids[0]) == {"mentor": "m0", "built": False, "deleted": False,
                                "new_cells": 0}
    assert w.status(ids[2])["deleted"]
    assert w.library() is None  # nothing published yet
    b = LibraryBuilder(p).run(once=True)
    assert b.applied == 9  # 8 adds and a tombstone
    s = w.status(ids[0])
    assert s["built"] and s["new_cells"] > 0
    snap = w.library()
    assert snap is not None and w.version == b.published[-1][0]
    ref, id_map = replay(p)
    assert differences(snap, ref, id_map) == []
    assert snap.stats()["demonstrations"] == 7 == ref.stats()["demonstrations"]
    assert not any(s.demo_id == ids[2] for s in snap.segments())
    start, goal = demos[0].states[0], demos[0].states[-1]
    assert snap.route(start, goal).cells == ref.route(start, goal).cells
    # the builder, reopened, goes on where it stopped: more uploads, the same equality
    for i, d in enumerate(block_demos(3, seed=5)):
        w.append(d, idempotency_key=f"more{i}")
    LibraryBuilder(p).run(once=True)
    ref, id_map = replay(p)
    assert differences(w.library(), ref, id_map) == []
    with KnowledgeLibrary.open(p) as lib:  # the store's tables agree with the snapshot
        assert differences(lib, ref, id_map) == []
    w.close()


def test_a_malformed_upload_is_refused_before_the_log(where):
    p = where("m")
    w, _ = _ingested(p, block_demos(1))
    bad = block_demos(1)[0]
    bad.states[3, 0] = np.nan
    with pytest.raises(DemonstrationError) as e:
        w.append(bad)
    assert e.value.field == "states"
    assert [k for _, k, _, _ in open_store(p, writer=False).log_entries()] == ["add"]
    w.close()


def test_a_late_commit_is_neither_skipped_nor_applied_out_of_order(where):
    """Upload A's transaction starts first (its id is taken at its first insert) but
    writes its log entry after B's and commits last, so A's position is the larger. A
    builder that read ``pos > last`` would apply B and never see A; one that ordered by
    position would apply B first. This one waits for A's transaction to end and applies
    A, then B, and a snapshot after one entry says it reflects one (PostgreSQL: many
    ingest processes write at once; SQLite has one writer at a time, so commit order is
    position order there)."""
    p = where("late")
    if not p.startswith("postgresql"):
        pytest.skip("SQLite serialises writers: a late commit cannot happen")
    a, b = block_demos(2)
    new_library(p).close()
    slow = open_store(p, writer=False)
    inside, release, got = threading.Event(), threading.Event(), {}

    def commit_late():
        with slow.transaction():
            got["a"] = slow.insert_demonstration(a, "a", 0)
            inside.set()
            release.wait(30)
            got["pos"] = slow.append_log("add", got["a"], applied=False)

    t = threading.Thread(target=commit_late)
    t.start()
    assert inside.wait(30)
    w = LogWriter(p)
    b_id, _ = w.append(b, "b")
    assert LibraryBuilder(p).run(once=True).applied == 0  # B is younger than A
    release.set()
    t.join()
    b_pos = [pos for pos, _, d, _ in open_store(p, writer=False).log_entries() if d == b_id]
    assert got["pos"] > b_pos[0]  # A's entry came last by position
    with KnowledgeLibrary.open(p, wait=True) as lib:
        assert [d for _, _, d in lib.apply_pending(1)] == [got["a"]]
        assert lib.publish_snapshot()[1] == 1
        assert [d for _, _, d in lib.apply_pending()] == [b_id]
        assert {s.demo_id for s in lib.segments()} == {got["a"], b_id}
        assert min(lib.segment_ids()) in {s.id for s in lib.segments() if s.demo_id == got["a"]}
    ref, id_map = replay(p)
    with KnowledgeLibrary.open(p) as lib:
        assert differences(lib, ref, id_map) == []
        assert lib.stats()["demonstrations"] == 2
    slow.close()
    w.close()


def test_a_tombstone_in_a_batch_keeps_the_batch_in_order(where):
    """One batch: delete X (added earlier), add A, delete A. Queued writes are flushed
    before a tombstone, so A's segments leave the tables as they leave memory."""
    p = where("tomb")
    x, a = block_demos(2)
    w, (x_id,) = _ingested(p, [x])
    LibraryBuilder(p).run(once=True)
    assert w.delete(x_id)
    a_id, _ = w.append(a, "a")
    assert w.delete(a_id)
    assert LibraryBuilder(p).run(once=True).applied == 3
    ref, id_map = replay(p)
    with KnowledgeLibrary.open(p) as lib:
        assert lib.segments() == [] and lib.stats()["demonstrations"] == 0
        assert differences(lib, ref, id_map) == []
    w.close()


def test_a_second_builder_waits_for_the_first(where):
    p = where("two")
    _ingested(p, block_demos(2))[0].close()
    first = KnowledgeLibrary.open(p, wait=True)
    second = LibraryBuilder(p)
    t = threading.Thread(target=second.run, kwargs={"once": True})
    t.start()
    time.sleep(1.0)
    assert t.is_alive() and second.applied == 0
    first.close()
    t.join(30)
    assert not t.is_alive() and second.applied == 2


def test_a_snapshot_is_the_library_read_only(tmp_path):
    lib = new_library(str(tmp_path / "s.sqlite"))
    demos = block_demos(5)
    for d in demos:
        lib.add(d)
    lib.delete_demonstration(3)
    version, pos = lib.publish_snapshot()
    snap = KnowledgeLibrary.from_snapshot(
        open_store(str(tmp_path / "s.sqlite"), writer=False).snapshot_data(version))
    assert differences(snap, lib) == []
    keys = ("cells", "edges", "segments", "demonstrations", "bytes", "log_bytes")
    assert {k: snap.stats()[k] for k in keys} == {k: lib.stats()[k] for k in keys}
    with pytest.raises(ReadOnly):
        snap.add(demos[0])
    with pytest.raises(ReadOnly):
        snap.demonstrations()
    with pytest.raises(ValueError):
        KnowledgeLibrary.from_snapshot(b"not a snapshot")
    lib.close()


def test_a_version_1_library_is_upgraded_with_its_log(tmp_path):
    """A library written before the log existed opens with every demonstration (and
    deletion) logged as applied: a builder finds nothing to redo."""
    p = str(tmp_path / "v1.sqlite")
    lib = new_library(p)
    for d in block_demos(4):
        lib.add(d)
    lib.delete_demonstration(2)
    n = lib.stats()["demonstrations"]
    lib.close()
    with sqlite3.connect(p) as db:  # back to version 1's tables
        db.executescript("DROP TABLE log; DROP TABLE snapshots; "
                         "UPDATE meta SET value = '1' WHERE key = 'schema_version';")
    with pytest.raises(ValueError, match="upgrade"):
        open_store(p, writer=False)
    lib = KnowledgeLibrary.open(p)
    assert lib.stats()["demonstrations"] == n == 3
    lib.close()
    entries = open_store(p, writer=False).log_entries()
    assert [(k, d, a) for _, k, d, a in entries] == [
        ("add", 1, 1), ("add", 2, 1), ("add", 3, 1), ("add", 4, 1), ("delete", 2, 1)]
    assert LibraryBuilder(p).run(once=True).applied == 0


def test_ingest_servers_log_and_the_builder_builds_through_http(tmp_path):
    """``serve --store``: an upload is answered queued, ``GET /v1/demonstrations/ID``
    follows it until built, reads come from the builder's snapshots, and a delete
    travels through the log as a tombstone."""
    import httpx

    from crowdskill.service.testing import Builder, Server, add_mentor, wait_built
    from test_service import H, demo_json
    pg = _postgres()
    lib = f"ingest_{uuid.uuid4().hex[:8]}"
    ann, bob = (add_mentor(tmp_path, m, store=pg) for m in ("ann", "bob"))
    from crowdskill.library.store_postgres import location
    from crowdskill.service.cli import builtin_library
    builtin_library(tmp_path, "block", pg, library=lib)  # the block's, under a fresh name
    with Server(tmp_path, store=pg, libraries=()) as s, Builder(pg, lib):
        c = httpx.Client(base_url=s.url, timeout=30)
        ids = []
        for i in range(3):
            r = c.post("/v1/demonstrations", params={"library": lib}, json=demo_json(40 + i),
                       headers=H(ann))
            assert r.status_code == 201 and r.json()["queued"], r.text
            assert r.json()["new_cells"] is None  # the key stays; the builder counts later
            ids.append(r.json()["id"])
        assert sum(wait_built(c, i, lib, H(ann))["new_cells"] for i in ids) > 0
        assert c.get(f"/v1/demonstrations/{ids[0]}", params={"library": lib},
                     headers=H(bob)).status_code == 404
        deadline = time.time() + 30
        while c.get(f"/v1/libraries/{lib}", headers=H(ann)).json().get(
                "demonstrations") != 3 and time.time() < deadline:
            time.sleep(0.2)
        st = c.get(f"/v1/libraries/{lib}", headers=H(ann)).json()
        assert st["demonstrations"] == 3 and st["segments"] > 0
        d = demo_json(40)
        r = c.post(f"/v1/libraries/{lib}/route", headers=H(ann),
                   json={"start": d["states"][0], "goal": d["states"][-1]})
        assert r.status_code == 200 and r.json()["cells"], r.text  # demo 40's own motion
        ref, _ = replay(location(pg, lib))  # the snapshot's route is the rebuilt library's
        want = ref.route(np.asarray(d["states"][0]), np.asarray(d["states"][-1])).to_dict()
        assert np.isclose(r.json()["cost"], want["cost"])
        assert np.allclose(r.json()["states"], want["states"])
        assert c.delete(f"/v1/libraries/{lib}/demonstrations/{ids[1]}",
                        headers=H(bob)).status_code == 404
        assert c.delete(f"/v1/libraries/{lib}/demonstrations/{ids[1]}",
                        headers=H(ann)).status_code == 200
        assert c.get(f"/v1/demonstrations/{ids[1]}", params={"library": lib},
                     headers=H(ann)).json()["deleted"]
        mine = c.get(f"/v1/libraries/{lib}/demonstrations", headers=H(ann)).json()
        assert [r["id"] for r in mine["demonstrations"]] == [ids[0], ids[2]]
        deadline = time.time() + 30
        while c.get(f"/v1/libraries/{lib}", headers=H(ann)).json()[
                "demonstrations"] != 2 and time.time() < deadline:
            time.sleep(0.2)
        assert c.get(f"/v1/libraries/{lib}", headers=H(ann)).json()["demonstrations"] == 2
    ref, id_map = replay(location(pg, lib))
    with KnowledgeLibrary.open(location(pg, lib)) as built:
        assert differences(built, ref, id_map) == []
        assert not any(s.demo_id == ids[1] for s in built.segments())


def _postgres():
    import os
    pg = os.environ.get("CROWDSKILL_TEST_POSTGRES")
    if not pg:
        if os.environ.get("CROWDSKILL_REQUIRE_POSTGRES"):
            pytest.fail("CROWDSKILL_TEST_POSTGRES is not set")
        pytest.skip("no PostgreSQL server (set CROWDSKILL_TEST_POSTGRES)")
    return pg


def test_rate_limits_are_shared_by_every_ingest_process():
    """Two ingest processes draw on one bucket per token: a mentor cannot double the
    budget by spreading requests over servers."""
    from crowdskill.service.auth import SharedRateLimiter
    pg = _postgres()
    a, b = SharedRateLimiter(pg, 6), SharedRateLimiter(pg, 6)
    key = uuid.uuid4().hex
    answers = [lim.allow(key) for lim in (a, b) * 4]
    assert answers == [True] * 6 + [False] * 2
    assert a.allow(uuid.uuid4().hex)  # another token has its own bucket


def test_the_scale_benchmark_loses_and_duplicates_nothing(tmp_path):
    """``bench scale --quick`` against the test server: every acknowledged upload stored
    once through an ingest process's and the builder's SIGKILL, and the final snapshot
    equal to the library rebuilt offline from the log."""
    import json
    import subprocess
    import sys
    pg = _postgres()
    out = tmp_path / "scale.json"
    subprocess.run([sys.executable, "-m", "crowdskill.cli", "bench", "scale", "--quick",
                    "--store", pg, "--json", str(out)], check=True, timeout=600)
    r = json.loads(out.read_text())
    assert r["acknowledged"] == r["uploads"] == r["stored"] == 600
    assert r["lost"] == 0 and r["duplicates"] == 0
    assert r["snapshot_equals_rebuild"] and r["builder_lag_s"] is not None
    assert r["unbuilt"] == 0 and r["snapshot_entries"] >= r["stored"]
    assert [k["process"] for k in r["kills"]] == ["ingest-2", "builder"]
    assert {"commit", "argv"} <= set(r["provenance"])


def test_a_library_travels_as_its_snapshot():
    """Pickled (a Ray worker's copy), a library is its snapshot: the same cells, index
    and segments, deletions included (a rebuild from the raw log would not keep a
    deleted demonstration's cells), and read-only."""
    import pickle
    lib = new_library()
    demos = block_demos(6)
    for d in demos:
        lib.add(d)
    lib.delete_demonstration(2)
    copy = pickle.loads(pickle.dumps(lib))
    assert differences(copy, lib) == [] and copy.n_cells == lib.n_cells
    start, goal = demos[0].states[0], demos[0].states[-1]
    assert copy.route(start, goal).segments == lib.route(start, goal).segments
    assert copy.locate(start) == lib.locate(start)
    with pytest.raises(ReadOnly):
        copy.add(demos[0])
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 9), np.linspace(-1, 1, 9)), -1).reshape(-1, 2)
    pre = new_library(preallocated=grid)
    for d in demos:
        pre.add(d)
    assert differences(pickle.loads(pickle.dumps(pre)), pre) == []


def test_a_librarys_copy_lists_each_cells_segments_in_the_originals_order():
    """Evictions leave the original's per-cell edge sets with another history than the
    copy's, so a set's own order would differ and a Ray worker's GP would see its rows
    in another order (the bottle's controls then differed in the last bits, and later
    in the outcome). The order is canonical instead, and a copy's controls are the
    original's to the bit."""
    import pickle

    from crowdskill.envs.block import BlockEnv
    from crowdskill.goals import Region
    from crowdskill.synthesis import SkillController
    lib = new_library(cell_size=0.05, segment_points=5, max_segments_per_edge=2,
                      max_segments_per_cell=3)
    for d in block_demos(40, seed=3, noise=0.4):
        lib.add(d)
    copy = pickle.loads(pickle.dumps(lib))
    cells = range(lib.n_cells)
    assert any(len(lib.segments_from(c)) > 1 for c in cells)
    assert [copy.segments_from(c) for c in cells] == [lib.segments_from(c) for c in cells]
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    env = BlockEnv()

    def controls(library):
        ctl, out = SkillController(library, goal, replan_period=0.0), []
        env.reset(seed=0, options={"state": [0.2, 0.1], "goal": [0.8, 0.0]})
        ctl.reset(env.state)
        for k in range(60):
            u = ctl(env.state, k * env.dt)
            env.step(u)
            out.append(np.asarray(u, float).tobytes())
        return out

    assert controls(copy) == controls(lib)
