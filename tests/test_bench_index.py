"""The index benchmark's runners: every method makes the same decisions on a small
stream, and the library-call timings are taken without disturbing what is scored."""
import numpy as np
import pytest

from crowdskill.bench import index_bench as ib
from crowdskill.bench.streams import crowd_trajectories


@pytest.fixture(scope="module")
def stream():
    trajs = crowd_trajectories(6, 20, 100, step=0.01, seed=5)
    pts = np.concatenate(trajs)[::7]
    # held-out states within t of a cell (queries) and farther than t (adds)
    held = np.vstack([pts + 0.002, pts + 0.5])
    return trajs, np.ascontiguousarray(held, np.float32)


@pytest.mark.parametrize("method", ["dualgraph", "hnswlib", "usearch", "faiss", "ckdtree"])
def test_runners_agree_and_time_the_library_calls(stream, method):
    trajs, held = stream
    t = 0.03
    res = ib.run_one(method, trajs, held, None, t, 6, "trajectory", 256)
    ref = ib.run_one("brute", trajs, held, None, t, 6, "trajectory", 256)
    assert ref["false_new"] == ref["false_merge"] == 0
    assert res["false_new"] + res["false_merge"] == 0
    # every method makes the exact rule's cells; the timed adds come after scoring and
    # are not counted in the stream's cells
    assert res["cells"] == ref["cells"]
    assert res["query_us"] > 0
    if method == "ckdtree":
        assert res["insert_us"] is None  # rebuilt in bulk, no single-point add
    else:
        assert res["insert_us"] > 0 and res["insert_points"] == len(held) // 2


@pytest.mark.parametrize("method", ["dualgraph", "hnswlib", "usearch", "faiss"])
def test_timed_adds_really_add_to_the_library(stream, method):
    trajs, held = stream
    runner, _ = ib.make_runner(method, 6, 0.03, 256)
    runner.stream(trajs)
    before = runner.added()
    far = np.ascontiguousarray(held + 0.5, np.float32)  # farther than t from every cell
    out = ib._library_calls(runner, held, far, n=40)
    assert out["insert_points"] == 40
    assert runner.added() == before + 40


def test_sampled_check_counts_only_the_sampled_decisions():
    from crowdskill.bench.verify import score_decisions
    from crowdskill.index import ExactIndex
    rng = np.random.default_rng(0)
    Q = rng.random((3000, 2)).astype(np.float32)
    ex = ExactIndex(2, 0.05)
    ids, created = ex.propose_batch(Q)
    assert score_decisions(ex.centres, Q, ids, created, 0.05) == (0, 0)
    # send 200 merges to a cell that is not their nearest: false merges by construction
    bad = rng.choice(np.flatnonzero(~created), 200, replace=False)
    ids = ids.copy()
    ids[bad] = (ids[bad] + 1) % len(ex)
    full = score_decisions(ex.centres, Q, ids, created, 0.05)
    assert full[1] == 200
    assert score_decisions(ex.centres, Q, ids, created, 0.05, sample=len(Q)) == full
    half = score_decisions(ex.centres, Q, ids, created, 0.05, sample=1500)
    assert 60 < half[1] < 140  # about half of them, never more than were made


def test_calibration_reaches_the_target_in_a_few_passes_in_24d(monkeypatch):
    """Trajectory cells grow like t^-2..3 in any dimension; a first guess of t^-(D/2)
    moved t by 3 % a pass in 24-D and did not arrive in 12 passes."""
    from crowdskill.bench import index_bench
    calls = []

    def count(points, dim, t):  # cells ~ t^-2.5, 1.4x the target at the start
        calls.append(t)
        return int(1.4e6 * (t / 0.1) ** -2.5)

    monkeypatch.setattr(index_bench, "_count_cells", count)
    t = index_bench._calibrate(lambda t: None, 24, 1_000_000, 0.1, lambda m: None)
    assert abs(1.4e6 * (t / 0.1) ** -2.5 - 1e6) <= 0.05 * 1e6
    assert len(calls) <= 4


def _reference_score(C, Q, ids, created, t):
    """The exact rule, decision by decision, by brute force."""
    fn = fm = 0
    n = 0
    for q, j, c in zip(np.asarray(Q, float), ids, created):
        d = np.linalg.norm(np.asarray(C[:n], float) - q, axis=1)
        if c:
            fn += bool(len(d) and d.min() <= t)
            n += 1
        else:
            dj = d[j]
            fm += bool(dj > t * (1 + 1e-6) or np.any(np.delete(d, j) <= dj * (1 - 1e-6)))
    return fn, fm


@pytest.mark.parametrize("dim", [3, 24])
def test_the_checker_agrees_with_brute_force_on_false_new_cells_and_merges(dim):
    """Merges turned into new cells (false "new" by construction) and merges sent to a
    cell that is not the nearest are counted as the exact rule counts them, across the
    checker's query blocks."""
    from crowdskill.bench import verify
    from crowdskill.index import ExactIndex
    rng = np.random.default_rng(dim)
    t = 0.12 if dim == 3 else 1.3
    Q = rng.random((2600, dim)).astype(np.float32)
    ids, created = ExactIndex(dim, t).propose_batch(Q)
    flip = set(rng.choice(np.flatnonzero(~created), 30, replace=False).tolist())
    C, new_ids, new_created, remap = [], [], [], {}
    for i in range(len(Q)):
        if created[i] or i in flip:
            if created[i]:
                remap[int(ids[i])] = len(C)
            new_ids.append(len(C))
            C.append(Q[i])
            new_created.append(True)
        else:
            new_ids.append(remap[int(ids[i])])
            new_created.append(False)
    C, ids, created = np.array(C), np.array(new_ids), np.array(new_created)
    merges = np.flatnonzero(~created)
    bad = rng.choice(merges, 25, replace=False)
    ids[bad] = (ids[bad] + 1) % int(ids[bad].max() + 1)
    want = _reference_score(C, Q, ids, created, t)
    assert want[0] >= 30 and want[1] >= 25
    assert verify.score_decisions(C, Q, ids, created, t) == want
    j, d = verify.exact_nearest(C, Q[:300])
    D = np.linalg.norm(C[None].astype(float) - Q[:300, None].astype(float), axis=2)
    assert np.array_equal(j, D.argmin(1)) and np.allclose(d, D.min(1))
