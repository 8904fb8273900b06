import numpy as np
import pytest
from scipy.spatial import cKDTree

from crowdskill.bench.streams import crowd_trajectories, uniform
from crowdskill.bench.verify import exact_nearest, score_decisions
from crowdskill.index import DualGraphIndex, ExactIndex
from crowdskill.index._dg import diversify
from crowdskill.index._idg import idg_search


def _stream(index, trajs, chain=True):
    ids, created = [], []
    for tr in trajs:
        i, c = index.propose_batch(tr, chain=chain)
        ids.append(i)
        created.append(c)
    return np.concatenate(trajs), np.concatenate(ids), np.concatenate(created)


@pytest.mark.parametrize("dim", [2, 12])
def test_trajectory_stream_agrees_with_exact(dim):
    trajs = crowd_trajectories(dim, 120, 150, step=0.01, seed=3)
    t = 0.03
    dgi = DualGraphIndex(dim, t, capacity=16)
    Q, ids, created = _stream(dgi, trajs)
    ex = ExactIndex(dim, t)
    _, _, created_ex = _stream(ex, trajs)
    fn, fm = score_decisions(dgi.centres, Q, ids, created, t)
    assert fn + fm <= 0.005 * len(dgi), (fn, fm, len(dgi))
    assert abs(len(dgi) - len(ex)) <= 0.005 * len(ex) + 1
    assert len(dgi) == int(created.sum())
    # cells are more than t apart when no decision was wrong: a cell can lie within t of
    # an earlier one only if creating it was a false "new", so at most fn cells do
    C = np.asarray(dgi.centres, np.float64)
    close = cKDTree(C).query_pairs(t * (1 - 1e-5), output_type="ndarray")
    late = np.unique(close.max(axis=1)) if len(close) else np.zeros(0, int)
    assert len(late) <= fn, (len(late), fn, fm)
    if fn == 0:  # nearest other cell of every cell (column 0 is the cell itself)
        d2, _ = cKDTree(C).query(C, k=2)
        assert d2[:, 1].min() > t * (1 - 1e-5), d2[:, 1].min()


def test_uniform_stream_agrees_with_exact():
    X = uniform(6, 4000, seed=1)
    t = 0.35
    dgi = DualGraphIndex(6, t)
    ids, created = dgi.propose_batch(X)
    fn, fm = score_decisions(dgi.centres, X, ids, created, t)
    assert fn + fm <= 0.01 * len(dgi), (fn, fm, len(dgi))


def test_exact_index_makes_no_wrong_decision():
    trajs = crowd_trajectories(5, 40, 100, step=0.02, seed=0)
    ex = ExactIndex(5, 0.05)
    Q, ids, created = _stream(ex, trajs)
    assert score_decisions(ex.centres, Q, ids, created, 0.05) == (0, 0)


def test_locate_finds_exact_nearest_near_cells():
    dim, t = 12, 0.03
    dgi = DualGraphIndex(dim, t)
    _stream(dgi, crowd_trajectories(dim, 200, 150, step=0.01, seed=5))
    held = np.concatenate(crowd_trajectories(dim, 40, 150, step=0.01, seed=77))
    j_ex, d_ex = exact_nearest(dgi.centres, held)
    near = d_ex <= t
    assert near.sum() > 50
    hits = [dgi.locate(q)[0] == j for q, j in zip(held[near], j_ex[near])]
    assert np.mean(hits) >= 0.95
    ids, dist = dgi.locate_batch(held[near])
    assert np.mean(ids == j_ex[near]) >= 0.95
    c, d = dgi.locate(held[near][0])
    assert d == pytest.approx(np.linalg.norm(dgi.centres[c] - held[near][0]), rel=1e-4)


def test_idg_search_is_monotonic_and_preserves_paths():
    # without upper layers every IDG search starts at cell 0, so the search for a
    # cell's own centre must retrace its insertion path and end on that cell
    rng = np.random.default_rng(0)
    X = rng.random((600, 3), dtype=np.float32)
    dgi = DualGraphIndex(3, 0.05, upper_stride=10**6)
    dgi.propose_batch(X)
    C, idg = dgi.centres, dgi._idg
    n = len(dgi)
    assert n > 100
    # the IDG is a tree rooted at cell 0: every other cell sits in exactly one list, and
    # each list's last-child pointer is the end of its sibling chain
    parent = np.full(n, -1)
    for p in range(n):
        c, last = idg[0, p], -1
        while c != -1:
            assert parent[c] == -1 and c > p, (p, c)
            parent[c], last, c = p, c, idg[1, c]
        assert idg[2, p] == last
    assert parent[0] == -1 and np.all(parent[1:] >= 0)
    for g in range(n):
        q = C[g]
        # the cell's insertion path: its chain of ancestors, from the root down to g
        path = [g]
        while path[-1] != 0:
            path.append(int(parent[path[-1]]))
        path = path[::-1]
        d_path = [float(((C[a] - q) ** 2).sum()) for a in path]
        # Alg. 1 moved along this path for q, so distances to q strictly decrease on it
        assert all(b < a for a, b in zip(d_path, d_path[1:])), (g, path, d_path)
        assert d_path[-1] == 0.0
        # Alg. 1, written out: record the nodes the walk moves to; a search for g's own
        # centre must retrace exactly that path (lists are append-only)
        k, dk = 0, d_path[0]
        walk, c = [0], idg[0, 0]
        while c != -1:
            dc = float(((C[c] - q) ** 2).sum())
            if dc < dk:
                k, dk, c = int(c), dc, idg[0, c]
                walk.append(k)
            else:
                c = idg[1, c]
        assert walk == path, (g, walk, path)
        assert k == g and dk == 0.0
        kk, dd, evals = idg_search(dgi._X, idg, q, 0, d_path[0])
        assert kk == g and dd == 0.0 and evals >= len(path) - 1


def test_diversification_rule_fig3():
    # base p at the origin; a, b kept; q' is closer to a than to p, so it is pruned
    X = np.array([[0, 0], [1, 0], [0, 1], [1.6, 0.1], [-1.2, 0]], np.float32)
    p, cand = 0, np.array([1, 2, 3, 4], np.int32)
    d = ((X[cand] - X[p]) ** 2).sum(axis=1).astype(np.float32)
    out = np.empty(4, np.int32)
    kept, _ = diversify(X, p, cand, d, 4, 4, 1.0, out)
    assert sorted(out[:kept].tolist()) == [1, 2, 4]
    kept, _ = diversify(X, p, cand, d, 4, 2, 1.0, out)  # truncated at R
    assert out[:kept].tolist() == [1, 2]
    kept, _ = diversify(X, p, cand, d, 4, 4, 9.0, out)  # alpha = 3 keeps q'
    assert sorted(out[:kept].tolist()) == [1, 2, 3, 4]


@pytest.mark.parametrize("cls", [DualGraphIndex, ExactIndex])
def test_save_load_round_trip(tmp_path, cls):
    trajs = crowd_trajectories(4, 30, 80, step=0.02, seed=2)
    a = cls(4, 0.05)
    _stream(a, trajs)
    a.save(tmp_path / "idx.npz")
    b = cls.load(tmp_path / "idx.npz")
    assert len(b) == len(a)
    np.testing.assert_array_equal(a.centres, b.centres)
    held = np.concatenate(crowd_trajectories(4, 5, 80, step=0.02, seed=9))
    np.testing.assert_array_equal(a.locate_batch(held)[0], b.locate_batch(held)[0])
    more = crowd_trajectories(4, 10, 80, step=0.02, seed=10)
    np.testing.assert_array_equal(_stream(a, more)[1], _stream(b, more)[1])


@pytest.mark.parametrize("cls", [DualGraphIndex, ExactIndex])
def test_bad_input_is_rejected_and_changes_nothing(cls):
    a = cls(3, 0.1)
    a.propose_batch(np.random.default_rng(0).random((50, 3)))
    before = (len(a), a.centres.copy())
    for bad in ([0.1, 0.2], [0.1, 0.2, 0.3, 0.4], [0.1, np.nan, 0.2], [np.inf, 0, 0]):
        with pytest.raises(ValueError):
            a.propose(bad)
        with pytest.raises(ValueError):
            a.locate(bad)
    with pytest.raises(ValueError, match="row 1"):
        a.propose_batch([[0.1, 0.2, 0.3], [0.1, np.nan, 0.3]])
    with pytest.raises(ValueError):
        a.propose_batch(np.zeros((4, 2)))
    assert len(a) == before[0]
    np.testing.assert_array_equal(a.centres, before[1])


@pytest.mark.parametrize("cls", [DualGraphIndex, ExactIndex])
def test_load_rejects_truncated_or_foreign_files(tmp_path, cls):
    a = cls(3, 0.1)
    a.propose_batch(np.random.default_rng(0).random((200, 3)))
    a.save(tmp_path / "ok.npz")
    raw = (tmp_path / "ok.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not an index at all")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    for name in ("cut.npz", "junk.npz", "other.npz"):
        with pytest.raises(ValueError):
            cls.load(tmp_path / name)


INDEXES = [DualGraphIndex, ExactIndex]


@pytest.mark.parametrize("cls", INDEXES)
def test_every_index_honours_the_cell_index_protocol(cls):
    t = 0.1
    a = cls(3, t)
    X = np.random.default_rng(4).random((300, 3)).astype(np.float32)
    ids, created = a.propose_batch(X)
    n = len(a)
    assert n == created.sum() and a.centres.shape == (n, 3) and a.stats()["cells"] == n
    # the allocation rule: every point lies within t of its cell
    assert (np.linalg.norm(X - a.centres[ids], axis=1) <= t + 1e-6).all()
    # locate finds the nearest cell (the dual graph nearly always)
    Q = np.random.default_rng(5).random((200, 3)).astype(np.float32)
    found = np.array([a.locate(q)[0] for q in Q])
    nearest = np.argmin(((Q[:, None] - a.centres[None]) ** 2).sum(-1), axis=1)
    assert (found == nearest).mean() >= 0.97
    c, d = a.locate(Q[0])
    assert d == pytest.approx(np.linalg.norm(Q[0] - a.centres[c]), abs=1e-6)
    for cell in (0, n // 2, n - 1):
        nb = a.neighbours(cell)
        assert nb.dtype == np.int64 and len(nb) > 0 and cell not in nb
        assert ((nb >= 0) & (nb < n)).all()
        assert len(a.neighbours(cell, k=2)) == min(2, len(nb))
        np.testing.assert_array_equal(a.neighbours(cell, k=2), nb[:2])
    with pytest.raises(IndexError):
        a.neighbours(n)
    with pytest.raises(ValueError):
        a.centres[0, 0] = 1.0  # read-only


def test_dual_graph_load_rejects_ids_out_of_range_and_headers_without_cells(tmp_path):
    import json
    a = DualGraphIndex(3, 0.1)
    a.propose_batch(np.random.default_rng(0).random((2000, 3)))
    a.save(tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz") as z:
        arrs = {k: z[k] for k in z.files}
    bad = dict(arrs, dg=arrs["dg"].copy())
    bad["dg"][5, 1] = 10 ** 6
    np.savez(tmp_path / "ids.npz", **bad)
    header = json.loads(bytes(arrs["header"]).decode())
    del header["cells"]
    np.savez(tmp_path / "header.npz", **dict(arrs, header=np.frombuffer(
        json.dumps(header).encode(), np.uint8)))
    assert len(arrs["up"]) and arrs["up"][0, 0] >= 2  # the index has an upper level
    for k, where, v in (("up", (0, 1), -5), ("up", (0, 2), 10 ** 6), ("idg", (0, 3), 10 ** 6)):
        bad = dict(arrs, **{k: arrs[k].copy()})
        bad[k][where] = v
        np.savez(tmp_path / f"{k}{v}.npz", **bad)
    for name, says in (("ids.npz", "cell ids out of range"), ("header.npz", "incomplete"),
                       ("up-5.npz", "upper-level arrays hold cell ids out of range"),
                       (f"up{10 ** 6}.npz", "upper-level arrays hold cell ids out of range"),
                       (f"idg{10 ** 6}.npz", "cell ids out of range")):
        with pytest.raises(ValueError, match=says):
            DualGraphIndex.load(tmp_path / name)
    assert len(DualGraphIndex.load(tmp_path / "ok.npz")) == len(a)


def test_parameters_are_validated():
    with pytest.raises(ValueError):
        DualGraphIndex(0, 0.1)
    with pytest.raises(ValueError):
        DualGraphIndex(3, -1.0)
    with pytest.raises(ValueError):
        DualGraphIndex(3, 0.1, prune_alpha=0.5)
    with pytest.raises(ValueError):
        DualGraphIndex(3, 0.1, idg_parent="nope")


def test_counters_and_stats():
    a = DualGraphIndex(3, 0.1)
    a.propose_batch(np.random.default_rng(0).random((300, 3)))
    s = a.stats()
    assert s["cells"] == len(a) and s["proposes"] == 300
    assert s["dist_evals_per_propose"] > 0
    a.locate([0.5, 0.5, 0.5])
    assert a.stats()["locates"] == 1
