"""A task in phases: regions re-expressed on a phase's space, phase spaces, and the
controller that runs one member per phase."""
import numpy as np
import pytest

from crowdskill.demonstrations import Demonstration, DemonstrationError
from crowdskill.goals import Region
from crowdskill.library import KnowledgeLibrary
from crowdskill.phases import Phase, Phases, subspace
from crowdskill.space import StateSpace
from crowdskill.synthesis import GoalConditioned, PhasedController

SPACE = StateSpace(["a", "b", "c"], [0.0, -2.0, 0.0], [1.0, 2.0, 10.0])
CONTROLS = StateSpace(["u"], [-1.0], [1.0])


def test_a_region_on_another_space_keeps_its_box_and_its_predicate():
    r = Region(SPACE, {"c": (4.0, 6.0)}, predicate=lambda S: S[:, 1] > 0, dims=("b",))
    other = StateSpace(["c", "b"], [0.0, -2.0], [10.0, 2.0])  # fewer, in another order
    on = r.on(other)
    S = np.array([[0.5, 1.0, 5.0], [0.5, -1.0, 5.0], [0.5, 1.0, 7.0]])  # rows in SPACE
    here = S[:, [2, 1]]                                                 # the same, (c, b)
    np.testing.assert_array_equal(r.contains(S), [True, False, False])
    np.testing.assert_array_equal(on.contains(here), r.contains(S))
    assert on.space is other and on.name == r.name
    # a dimension the box bounds or the predicate reads must be there
    with pytest.raises(ValueError, match=r"\['b'\] are not dimensions"):
        r.on(StateSpace(["c"], [0.0], [10.0]))
    with pytest.raises(ValueError, match=r"\['c'\] are not dimensions"):
        r.on(StateSpace(["b"], [-2.0], [2.0]))
    # a predicate that reads every dimension (the default) cannot move to fewer
    whole = Region(SPACE, predicate=lambda S: S[:, 0] > 0.5)
    with pytest.raises(ValueError, match="not dimensions"):
        whole.on(other)
    assert whole.on(SPACE) is whole
    with pytest.raises(ValueError, match=r"dims \['d'\]"):
        Region(SPACE, predicate=lambda S: S[:, 0] > 0, dims=("d",))


def test_a_weight_makes_cells_finer_and_validation_accepts_what_the_task_does():
    sub = subspace(SPACE, ["c", "a"], {"c": 2.0})
    assert sub.names == ["c", "a"]
    np.testing.assert_allclose(sub.span, [5.0, 1.0])  # c's range halved: distances doubled
    x, y = np.array([[4.0, 0.5]]), np.array([[5.0, 0.5]])
    assert np.linalg.norm(sub.encode(x) - sub.encode(y)) == pytest.approx(0.2)
    # what the task's space accepts (its range and 5 %), this accepts; beyond, neither
    edge = SPACE.high[2] + 0.99 * SPACE.tolerance * SPACE.span[2]
    beyond = SPACE.high[2] + 1.01 * SPACE.tolerance * SPACE.span[2]
    assert not SPACE.out_of_range([[0.5, 0.0, edge]]).any()
    assert not sub.out_of_range([[edge, 0.5]]).any()
    assert sub.out_of_range([[beyond, 0.5]])[0, 0]
    assert sub.out_of_range([[0.5, 1.2]])[0, 1]  # an unweighted dimension: as before
    with pytest.raises(ValueError, match=r"\['d'\] are not dimensions"):
        subspace(SPACE, ["a", "d"])
    wide = subspace(SPACE, ["b"], {"b": 0.5})  # coarser: a range wider than the task's
    np.testing.assert_allclose(wide.span, [8.0])
    assert wide.tolerance == 0.0 and not wide.out_of_range([[3.9]]).any()
    # a tolerance per dimension survives the store's round trip; equal spaces are equal
    assert StateSpace.from_dict(sub.to_dict()) == sub and sub.tolerances.shape == (2,)
    assert StateSpace(["a", "b"], [0, 0], [1, 1], tolerance=[0.05, 0.05]) == StateSpace(
        ["a", "b"], [0, 0], [1, 1])


def test_phases_check_their_dimensions_and_cut_each_demonstration():
    first, second = subspace(SPACE, ["a"]), subspace(SPACE, ["c", "b"])
    ph = Phases(SPACE, [Phase("first", first), Phase("second", second)],
                lambda s, prev: "second" if s[0] > 0.5 else "first")
    assert ph.select(np.array([0.7, 0, 0])) == "second" and len(ph) == 2
    X = np.arange(12, dtype=float).reshape(4, 3)
    np.testing.assert_array_equal(ph.cut("second", X), X[:, [2, 1]])
    d = Demonstration(np.arange(4) * 0.1, X * 0.1, np.zeros((4, 1)), mentor="m7",
                      source="self-practice", outcome="success")
    cut = ph.demonstrations([d])
    np.testing.assert_array_equal(cut["second"][0].states, d.states[:, [2, 1]])
    assert (cut["first"][0].mentor, cut["first"][0].source, cut["first"][0].outcome) == (
        "m7", "self-practice", "success")
    # a demonstration naming its columns in another order is cut by name
    named = Demonstration(d.t, d.states[:, [1, 2, 0]], d.controls, state_names=["b", "c", "a"])
    np.testing.assert_array_equal(ph.demonstrations([named])["second"][0].states,
                                  d.states[:, [2, 1]])
    with pytest.raises(DemonstrationError, match="state_names"):
        ph.demonstrations([Demonstration(d.t, d.states[:, :2], d.controls,
                                         state_names=["a", "b"])])
    with pytest.raises(ValueError, match="not a phase"):
        Phases(SPACE, [Phase("first", first), Phase("second", second)],
               lambda s, prev: "third").select(np.zeros(3))
    with pytest.raises(ValueError, match="select"):
        Phases(SPACE, [Phase("first", first), Phase("second", second)])
    with pytest.raises(ValueError, match=r"\['z'\] are not dimensions"):
        Phases(SPACE, [Phase("z", StateSpace(["z"], [0.0], [1.0]))])
    with pytest.raises(ValueError, match="its own space"):
        Phase("first", first, goal=Region(SPACE, {"a": (0.0, 0.1)}))


def _line(space, name, lo, hi, u, n=40):
    """Demonstrations that move ``name`` from ``lo`` to ``hi`` at control ``u``."""
    out = []
    for k in range(4):
        s = np.linspace(lo, hi, n) + 0.002 * k
        out.append(Demonstration(np.arange(n) * 0.1, s[:, None], np.full((n, 1), u)))
    lib = KnowledgeLibrary(space, CONTROLS, cell_size=0.1, segment_points=5)
    lib.add_many(out)
    return lib


@pytest.fixture(scope="module")
def two_phases():
    """Phase "up" moves a up (u = +1) to its own goal a >= 0.9; phase "down" moves c
    down (u = -1) to the episode's goal; c's phase once a >= 0.8."""
    up_space, down_space = subspace(SPACE, ["a"]), subspace(SPACE, ["c"])
    up_goal = Region(up_space, {"a": (0.9, 1.0)})
    phases = Phases(SPACE, [Phase("up", up_space, goal=up_goal), Phase("down", down_space)],
                    lambda s, prev: "down" if s[0] >= 0.8 else "up")
    libs = {"up": _line(up_space, "a", 0.0, 1.0, 1.0),
            "down": _line(down_space, "c", 10.0, 0.0, -1.0)}
    return phases, libs


def test_each_phase_acts_through_its_own_member_on_its_own_dimensions(two_phases):
    phases, libs = two_phases
    pol = PhasedController(phases, libs, lookahead=3)
    pol.set_goal(Region(SPACE, {"c": (0.0, 1.0)}))
    kept = pol.members["up"].controller
    first_goal = pol.members["down"].controller
    pol.set_goal(Region(SPACE, {"c": (2.0, 3.0)}))
    # the episode's goal rebuilds the member whose goal it is, not the phase's own
    assert pol.members["up"].controller is kept
    assert pol.members["down"].controller is not first_goal
    pol.reset(np.array([0.2, 0.0, 8.0]))
    u = pol(np.array([0.2, 0.0, 8.0]), 0.0)
    assert pol.phase == "up" and u[0] > 0.5  # the up library's data: +1
    u = pol(np.array([0.85, 0.0, 8.0]), 0.1)
    assert pol.phase == "down" and u[0] < -0.5  # the down library's: -1
    with pytest.raises(ValueError, match=r"no library for phase\(s\) \['down'\]"):
        PhasedController(phases, {"up": libs["up"]})


def test_one_phase_acts_as_the_plain_goal_conditioned_controller(two_phases):
    _, libs = two_phases
    lib = libs["down"]
    single = Phases.single(lib.space)
    goal = Region(lib.space, {"c": (0.0, 1.0)})
    ours, plain = PhasedController(single, {"task": lib}, seed=3), GoalConditioned(lib, seed=3)
    for pol in (ours, plain):
        pol.set_goal(goal)
        pol.reset(np.array([9.0]))
    for k, c in enumerate(np.linspace(9.0, 2.0, 15)):
        np.testing.assert_allclose(ours(np.array([c]), 0.1 * k), plain(np.array([c]), 0.1 * k))
        assert ours.decision.mode == plain.decision.mode


def test_a_phase_is_entered_once_the_rule_has_named_it_hold_steps_in_a_row(two_phases):
    """With ``hold`` 3 a flicker into the other phase is ignored; three steps in a row
    enter it; a new episode starts where its first state is."""
    phases, libs = two_phases
    held = Phases(SPACE, list(phases), lambda s, prev: "down" if s[0] >= 0.8 else "up",
                  hold=3)
    pol = PhasedController(held, libs, lookahead=3)
    pol.set_goal(Region(SPACE, {"c": (0.0, 1.0)}))
    pol.reset(np.array([0.2, 0.0, 8.0]))
    seen = []
    for k, a in enumerate([0.2, 0.85, 0.2, 0.85, 0.85, 0.85, 0.2]):
        pol(np.array([a, 0.0, 8.0]), 0.1 * k)
        seen.append(pol.phase)
    assert seen == ["up", "up", "up", "up", "up", "down", "down"]
    pol.reset(np.array([0.9, 0.0, 8.0]))
    pol(np.array([0.9, 0.0, 8.0]), 0.0)
    assert pol.phase == "down"
    with pytest.raises(ValueError, match="hold"):
        Phases(SPACE, list(phases), lambda s, prev: "up", hold=0)


def test_a_phase_with_features_cuts_through_them():
    """A phase's state may be features of the task's (not its columns)."""
    feats = StateSpace(["a-c"], [-10.0], [1.0])
    ph = Phases(SPACE, [Phase("diff", feats, features=lambda X: X[..., [0]] - X[..., [2]])])
    X = np.array([[0.5, 0.0, 2.0], [1.0, 1.0, 0.5]])
    np.testing.assert_allclose(ph.cut("diff", X), [[-1.5], [0.5]])
    d = Demonstration(np.arange(2) * 0.1, X, np.zeros((2, 1)), state_names=["a", "b", "c"])
    named = Demonstration(d.t, X[:, [2, 0, 1]], d.controls, state_names=["c", "a", "b"])
    np.testing.assert_allclose(ph.demonstrations([named])["diff"][0].states, [[-1.5], [0.5]])
