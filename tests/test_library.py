import numpy as np
import pytest

from crowdskill.demonstrations import Demonstration, DemonstrationError
from crowdskill.demonstrations.formats import read_parquet, write_parquet
from crowdskill.demonstrations.robomimic import read_robomimic, write_robomimic
from crowdskill.envs.block import BlockEnv
from crowdskill.goals import Region
from crowdskill.library import KnowledgeLibrary
from crowdskill.mentors.block import pd_mentor, record
from crowdskill.routing import NoRoute
from crowdskill.space import StateSpace


def block_demos(n, seed=0, noise=0.3):
    env = BlockEnv()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a, b = rng.uniform(0.05, 0.95, 2)
        out.append(record(env, pd_mentor(b, noise=noise, rng=rng), [a, 0.0], 80,
                          mentor=f"m{i % 3}", seed=int(rng.integers(1 << 30))))
    return out


def new_library(path=None, **kw):
    env = BlockEnv()
    kw.setdefault("cell_size", 0.04)
    kw.setdefault("segment_points", 4)
    return KnowledgeLibrary(env.state_space(), env.control_space(), path=path, **kw)


def test_space_encoding_wraps_angles():
    sp = StateSpace(["x", "th"], [0, -np.pi], [2, np.pi], periodic=["th"])
    assert sp.encoded_dim == 3
    a, b = sp.encode([1.0, np.pi - 0.01]), sp.encode([1.0, -np.pi + 0.01])
    assert np.linalg.norm(a - b) < 0.01
    assert np.linalg.norm(sp.encode([0, 0]) - sp.encode([2, 0])) == pytest.approx(1.0)
    np.testing.assert_allclose(sp.difference([0, np.pi - 0.1], [0, -np.pi + 0.1]), [0, -0.2], atol=1e-12)
    assert sp.wrap([0, 3 * np.pi])[1] == pytest.approx(-np.pi)
    assert StateSpace.from_dict(sp.to_dict()) == sp


@pytest.mark.parametrize("change, field, row", [
    (lambda d: setattr(d, "states", d.states[:, :1]), "states", None),
    (lambda d: d.states.__setitem__((5, 1), np.nan), "states", 5),
    (lambda d: d.controls.__setitem__((7, 0), np.inf), "controls", 7),
    (lambda d: d.states.__setitem__((3, 0), 7.0), "states", 3),
    (lambda d: d.t.__setitem__(4, d.t[3]), "t", 4),
    (lambda d: setattr(d, "outcome", "maybe"), "outcome", None),
    (lambda d: setattr(d, "source", "robot"), "source", None),
    (lambda d: setattr(d, "state_names", ["x", "speed"]), "state_names", None),
    (lambda d: setattr(d, "controls", d.controls[:-2]), "controls", None),
])
def test_bad_demonstrations_are_rejected_and_change_nothing(change, field, row):
    lib = new_library()
    good = block_demos(2)
    lib.add(good[0])
    before = lib.stats()
    bad = block_demos(2)[1]
    change(bad)
    with pytest.raises(DemonstrationError) as e:
        lib.add(bad)
    assert e.value.field == field
    assert e.value.row == row
    assert field in str(e.value)
    after = lib.stats()
    assert {k: after[k] for k in ("cells", "segments", "demonstrations")} == \
        {k: before[k] for k in ("cells", "segments", "demonstrations")}


def test_empty_and_one_point_demonstrations_are_rejected():
    lib = new_library()
    for n in (0, 1):
        with pytest.raises(DemonstrationError, match="t"):
            lib.add(Demonstration(np.arange(n, dtype=float), np.zeros((n, 2)), np.zeros((n, 1))))


def test_named_columns_are_reordered():
    lib = new_library()
    d = block_demos(1)[0]
    swapped = Demonstration(d.t, d.states[:, ::-1], d.controls, state_names=["v", "x"])
    lib.add(swapped)
    np.testing.assert_allclose(lib.demonstration(1).states, d.states)


def test_add_registers_segments_and_edges():
    lib = new_library(max_segments_per_edge=100)
    d = block_demos(1)[0]
    r = lib.add(d)
    s = lib.stats()
    assert r.new_cells == s["cells"] > 3
    n_seg = int(np.ceil((len(d) - 1) / 4))
    assert r.segments == s["segments"] == n_seg
    for sid in lib.segments_from(0):
        seg = lib.segment(sid)
        assert seg.src == 0
        np.testing.assert_allclose(seg.states[0], d.states[seg.start])


def test_route_stitches_segments_of_different_demonstrations():
    # demo A goes 0.2 -> 0.5, demo B goes 0.5 -> 0.8; no demonstration connects 0.2 to 0.8
    env = BlockEnv(friction_spread=0.0)
    lib = new_library()
    a = record(env, pd_mentor(0.5), [0.2, 0.0], 120, mentor="a")
    b = record(env, pd_mentor(0.8), [0.5, 0.0], 120, mentor="b")
    lib.add(a)
    lib.add(b)
    route = lib.route([0.2, 0.0], Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)}))
    mentors = {lib.segment(s).mentor for s in route.segments}
    assert mentors == {"a", "b"}
    assert route.states[0][0] == pytest.approx(0.2, abs=0.05)
    assert route.states[-1][0] == pytest.approx(0.8, abs=0.04)
    assert np.all(np.diff(route.t) > 0)
    assert route.cost == pytest.approx(sum(lib.segment(s).duration for s in route.segments))
    with pytest.raises(NoRoute) as e:
        lib.route([0.8, 0.0], [0.2, 0.0])
    assert e.value.leg == 0
    via = lib.route([0.2, 0.0], [0.8, 0.0], via=[[0.5, 0.0]])
    assert len(via.legs) == 2
    with pytest.raises(NoRoute) as e:
        lib.route([0.2, 0.0], Region(lib.space, {"x": (-5, -4)}))
    g = lib.graph()
    for a, b in zip(route.cells[:-1], route.cells[1:]):
        k = g.arc(a, b)
        assert (g.src[k], g.dst[k]) == (a, b)
    with pytest.raises(KeyError):
        g.arc(route.cells[-1], route.cells[0])


def test_bounded_growth_on_a_stationary_crowd():
    lib = new_library(max_segments_per_edge=3)
    sizes, new_cells = [], []
    for k, d in enumerate(block_demos(120, seed=1)):
        new_cells.append(lib.add(d).new_cells)
        sizes.append(lib.stats()["segments"])
    assert np.mean(new_cells[-20:]) < 0.25 * np.mean(new_cells[:20])
    # storage is bounded by cells x the per-cell cap, and its growth slows down
    assert sizes[-1] <= lib.n_cells * lib.max_segments_per_cell
    assert sizes[-1] - sizes[59] < 0.8 * sizes[59]
    assert all(len(lib.edge_segments(a, b)) <= 3 for a, b in lib.edges())
    assert all(len(lib.segments_from(c)) <= lib.max_segments_per_cell for c in range(lib.n_cells))


def test_the_robots_failures_are_logged_not_routed():
    import dataclasses
    lib = new_library(max_segments_per_edge=1)
    shown = block_demos(1, seed=2)[0]
    lib.add(dataclasses.replace(shown, outcome="failure"))
    kept, cells = set(lib.segment_ids()), lib.n_cells
    tried = dataclasses.replace(shown.validated(lib.space, lib.controls),
                                states=shown.states + 0.2, source="self-practice",
                                outcome="failure")
    r = lib.add(tried)
    assert (r.new_cells, r.segments) == (0, 0)
    assert set(lib.segment_ids()) == kept and lib.n_cells == cells
    assert lib.demonstration(r.demo_id).source == "self-practice"
    np.testing.assert_allclose(lib.demonstration(r.demo_id).states, tried.states)
    assert lib.rebuild().n_cells == cells
    # the robot's successes are routed like anyone's
    r = lib.add(dataclasses.replace(tried, outcome="success"))
    assert r.new_cells > 0 and r.segments > 0
    # ... but on a full edge a person's segment outranks the robot's, even its success
    before = {s.id for s in lib.segments() if s.source != "self-practice"}
    lib.add(dataclasses.replace(shown, source="self-practice", outcome="success"))
    assert before <= {s.id for s in lib.segments()}
    # and a person's success outranks a person's failure
    lib.add(dataclasses.replace(shown, outcome="success", mentor="another"))
    ours = [s for s in lib.segments() if s.source != "self-practice"]
    assert ours and all(s.outcome == "success" for s in ours)


def test_rebuild_from_the_raw_log():
    lib = new_library()
    for d in block_demos(10):
        lib.add(d)
    finer = lib.rebuild(cell_size=0.02)
    assert finer.stats()["demonstrations"] == 10
    assert finer.stats()["cells"] > lib.stats()["cells"]
    np.testing.assert_allclose(finer.demonstration(3).states, lib.demonstration(3).states)


def _graph_of(lib):
    """A library's cells and arcs as sets of states, whatever the ids."""
    C = {tuple(np.round(c, 9)) for c in lib.cell_states}
    S = lib.cell_states
    arcs = {(tuple(np.round(S[a], 9)), tuple(np.round(S[b], 9))) for a, b in lib.edges()}
    return C, arcs


def test_a_cover_library_is_the_same_for_any_order_of_its_demonstrations():
    demos = block_demos(24, seed=3)
    order = np.random.default_rng(0).permutation(len(demos))
    one, other = new_library(allocation="cover"), new_library(allocation="cover")
    one.add_many(demos)
    other.add_many([demos[i] for i in order])
    assert _graph_of(one) == _graph_of(other)
    assert one.n_cells == other.n_cells and one.stats()["segments"] == other.stats()["segments"]
    # every boundary joined its nearest cell, which lies within t
    for s in one.segments():
        z0 = one.space.encode(s.states[0])
        d = np.sqrt(((one.index.centres - z0) ** 2).sum(1))
        assert d[s.src] <= min(d.min() + 1e-6, one.cell_size + 1e-6)
    # a rebuild in a shuffled order gives it again; the paper's arrival order does not
    assert _graph_of(one.rebuild(order_seed=5)) == _graph_of(one)
    a, b = new_library(allocation="arrival"), new_library(allocation="arrival")
    a.add_many(demos)
    b.add_many([demos[i] for i in order])
    assert _graph_of(a) != _graph_of(b)
    with pytest.raises(ValueError, match="allocation"):
        new_library(allocation="random")


def test_a_cover_library_reopens_with_its_cells_and_routes(tmp_path):
    demos = block_demos(12, seed=4)
    lib = new_library(tmp_path / "lib.sqlite", allocation="cover")
    lib.add_many(demos)
    a, b = demos[0].states[0], demos[0].states[-1]
    route = lib.route(a, b)
    cells, stats = lib.cell_states.copy(), lib.stats()
    lib.close()
    again = KnowledgeLibrary.open(tmp_path / "lib.sqlite")
    assert again.allocation == "cover"
    np.testing.assert_array_equal(again.cell_states, cells)
    assert again.stats()["segments"] == stats["segments"]
    assert again.route(a, b).cells == route.cells
    again.add(demos[0])                    # one more, online: merged into the cover
    assert again.n_cells >= len(cells)
    again.close()


def test_a_cover_library_made_in_batches_replays_to_itself(tmp_path):
    """A cover's cells are allocated batch by batch (the crowd's, then a practice
    round's, then single uploads); a replay of the log (what `eval bottle --library` and
    a builder's check open) gives the library the file holds, not a cover of all."""
    from crowdskill.library.builder import differences, replay
    demos = block_demos(30, seed=6)
    lib = new_library(tmp_path / "lib.sqlite", allocation="cover")
    lib.add_many(demos[:18])
    lib.add_many(demos[18:26])
    for d in demos[26:]:
        lib.add(d)
    lib.delete_demonstration(20)
    lib.close()
    again = KnowledgeLibrary.open(tmp_path / "lib.sqlite")
    ref, ids = replay(tmp_path / "lib.sqlite")
    assert differences(again, ref, ids) == []
    # ... where a cover of every demonstration at once is another library
    assert _graph_of(again.rebuild()) != _graph_of(again)
    again.close()


def test_delete_demonstration_removes_its_segments():
    lib = new_library()
    for d in block_demos(3):
        lib.add(d)
    n = lib.stats()["segments"]
    lib.delete_demonstration(2)
    assert lib.stats()["segments"] < n
    assert all(s.demo_id != 2 for s in lib.segments())
    assert [d["id"] for d in lib.demonstrations()] == [1, 3]


def test_formats_round_trip(tmp_path):
    demos = block_demos(3)
    demos[1].outcome = "success"
    demos[2].meta = {"note": "x"}
    for write, read, name in ((write_parquet, read_parquet, "d.parquet"),
                              (write_robomimic, read_robomimic, "d.hdf5")):
        write(demos, tmp_path / name)
        back = read(tmp_path / name)
        assert len(back) == 3
        for a, b in zip(demos, back):
            np.testing.assert_allclose(a.t, b.t)
            np.testing.assert_allclose(a.states, b.states)
            np.testing.assert_allclose(a.controls, b.controls)
            assert (a.mentor, a.outcome, a.source) == (b.mentor, b.outcome, b.source)
        assert back[2].meta["note"] == "x"
