"""Phases found in the data: the mode, which side carries the goal, and each phase's
state, on pick-and-place episodes of a point gripper and a square block."""
import numpy as np
import pytest

from crowdskill.demonstrations import Demonstration
from crowdskill.phase_finder import Features, PhaseFinder, debounced, otsu
from crowdskill.space import StateSpace, wrap_angle

NAMES = ["hand_x", "hand_y", "hand_yaw", "contact", "block_x", "block_y", "block_yaw", "noise"]
SPACE = StateSpace(NAMES, [-2, -2, -np.pi, 0, -2, -2, -np.pi, -1], [2, 2, np.pi, 1, 2, 2, np.pi, 1],
                   periodic=["hand_yaw", "block_yaw"])


def _episode(rng, picks=3, n=30):
    """The hand goes from wherever it is to the block (yaw turned to the nearest of the
    block's four faces), grips it (contact 1, a flicker of one step on the way), carries
    it to a random place, lets go and moves off, turning; ``noise`` is noise."""
    hand, yaw = rng.uniform(-1.5, 1.5, 2), rng.uniform(-np.pi, np.pi)
    block, byaw = rng.uniform(-1.5, 1.5, 2), rng.uniform(-np.pi, np.pi)
    rows = []
    for _ in range(picks):
        # the grasp: the face nearest the hand's yaw
        grip = byaw + np.pi / 2 * np.round(wrap_angle(yaw - byaw) / (np.pi / 2))
        for s in np.linspace(0, 1, n):
            h = hand + s * (block - hand) + rng.normal(0, 0.003, 2)
            rows.append([*h, wrap_angle(yaw + s * wrap_angle(grip - yaw)), 0.0, *block, byaw, 0])
        rows[-n // 2][3] = 1.0                     # a flicker: no phase
        hand, yaw = block.copy(), grip
        target = rng.uniform(-1.5, 1.5, 2)
        for s in np.linspace(0, 1, n)[1:]:
            p = block + s * (target - block)
            rows.append([*p, yaw, 1.0, *p, byaw, 0])
        block = target
        away = rng.uniform(-1.5, 1.5, 2)          # let go, and move off somewhere
        turn = rng.uniform(-np.pi, np.pi)
        for s in np.linspace(0, 1, n // 2)[1:]:
            h = block + s * (away - block)
            rows.append([*h, wrap_angle(yaw + s * turn), 0.0, *block, byaw, 0])
        hand, yaw = away, wrap_angle(yaw + turn)
    X = np.array(rows)
    X[:, 7] = rng.uniform(-1, 1, len(X))
    return Demonstration(np.arange(len(X)) * 0.1, X, np.zeros((len(X), 1)))


@pytest.fixture(scope="module")
def found():
    rng = np.random.default_rng(0)
    demos = [_episode(rng) for _ in range(30)]
    return PhaseFinder(goal_dims=["block_x", "block_y"]).fit(SPACE, demos), demos


def test_the_mode_and_the_side_that_moves_the_goal(found):
    finder, _ = found
    r = finder.report_
    assert r["mode"] == "contact" and list(r["mode_candidates"]) == ["contact"]
    assert r["goal_phase"] == "contact-high"
    ph = finder.phases_
    assert [p.name for p in ph] == ["contact-low", "contact-high"]
    assert ph.select(np.array([0, 0, 0, 0.9, 0, 0, 0, 0])) == "contact-high"
    assert ph.select(np.array([0, 0, 0, 0.1, 0, 0, 0, 0])) == "contact-low"
    # the reach's goal is to enter the carry; the carry's is the episode's
    reach, carry = ph["contact-low"], ph["contact-high"]
    assert carry.goal is None and reach.goal.contains(
        ph.cut("contact-low", np.array([[0, 0, 0, 1.0, 0, 0, 0, 0]])))[0]
    assert not reach.goal.contains(ph.cut("contact-low", np.zeros((1, 8))))[0]


def test_the_reach_is_in_the_blocks_frame_and_sees_its_symmetry(found):
    finder, _ = found
    ph = finder.phases_
    reach = ph["contact-low"]
    names = reach.space.names
    assert set(names) == {"contact", "hand_x-rel", "hand_y-rel", "hand_yaw-block_yaw x4"}, names
    # the same hand relative to the block, wherever the block lies and whichever face
    a = np.array([0.3, -0.2, 0.5, 0.0, 0.1, 0.4, 0.2, 0.7])
    b = a.copy()
    b[[0, 1, 4, 5]] += (1.0, -0.5, 1.0, -0.5)
    b[2] += np.pi / 2                          # a quarter turn: the same grasp
    np.testing.assert_allclose(ph.cut("contact-low", a), ph.cut("contact-low", b), atol=0.05)
    c = a.copy()
    c[0] += 0.5                                # the hand elsewhere: another state
    assert np.abs(ph.cut("contact-low", c) - ph.cut("contact-low", a)).max() > 0.3
    # a feature is measured finely near the exit, where its spread there is the unit
    k = names.index("hand_x-rel")
    assert reach.space.span[k] < 20


def test_the_carry_keeps_the_goal_and_drops_what_it_predicts(found):
    finder, demos = found
    carry = finder.phases_["contact-high"]
    # the hand moves with the block while it is held: redundant; the noise tells nothing
    assert carry.space.names == ["contact", "block_x", "block_y"]
    cut = finder.phases_.demonstrations(demos[:2])
    np.testing.assert_array_equal(cut["contact-high"][0].states, demos[0].states[:, [3, 4, 5]])
    assert cut["contact-low"][0].states.shape == (len(demos[0]), 4)


def test_no_mode_is_one_phase_and_bad_parameters_are_named():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (200, 8))
    X[:, 3] = rng.uniform(0, 1, 200)          # spread, not two groups
    d = Demonstration(np.arange(200) * 0.1, X, np.zeros((200, 1)))
    finder = PhaseFinder(["block_x"]).fit(SPACE, [d])
    assert finder.report_["mode"] is None and len(finder.phases_) == 1
    with pytest.raises(ValueError, match="goal_dims"):
        PhaseFinder([]).fit(SPACE, [d])
    with pytest.raises(ValueError, match=r"\['cup'\]"):
        PhaseFinder(["cup"]).fit(SPACE, [d])
    with pytest.raises(ValueError, match="exit_spread"):
        PhaseFinder(["block_x"], exit_spread=0)


def test_otsu_debounce_and_features_on_their_own():
    thr, eta = otsu(np.r_[np.zeros(50), np.ones(50)])
    assert 0 < thr < 1 and eta == pytest.approx(1.0)
    assert otsu(np.linspace(0, 1, 100))[1] < 0.8
    np.testing.assert_array_equal(debounced(np.array([0, 0, 1, 0, 0, 1, 1, 1], bool), 2),
                                  [0, 0, 0, 0, 0, 1, 1, 1])
    f = Features([("dim", 1), ("residual", 0, (1,), 0.5, (2.0,), 0.1), ("angle", 0, 1, 4)])
    X = np.array([[1.0, 0.25], [0.0, 0.0]])
    np.testing.assert_allclose(f(X)[:, 0], [0.25, 0.0])
    np.testing.assert_allclose(f(X)[:, 1], np.arcsinh(np.array([0.0, -0.5]) / 0.1))
    np.testing.assert_allclose(f(X)[:, 2], wrap_angle(4 * np.array([0.75, 0.0])))


def test_a_goal_moved_on_the_low_side_is_entered_downward():
    """Flip the contact (0 while held): the carry is the low side, and the reach's goal
    is to go below the threshold, not above it."""
    rng = np.random.default_rng(2)
    demos = []
    for _ in range(20):
        d = _episode(rng)
        d.states[:, 3] = 1.0 - d.states[:, 3]
        demos.append(d)
    finder = PhaseFinder(goal_dims=["block_x", "block_y"]).fit(SPACE, demos)
    assert finder.report_["goal_phase"] == "contact-low"
    ph = finder.phases_
    reach = ph["contact-high"]
    assert ph["contact-low"].goal is None
    assert reach.goal.contains(ph.cut("contact-high", np.zeros((1, 8))))[0]
    assert not reach.goal.contains(ph.cut("contact-high", np.array([[0, 0, 0, 1.0, 0, 0, 0, 0]])))[0]


def test_the_mode_may_be_a_goal_dimension_and_too_few_changes_are_no_phases():
    rng = np.random.default_rng(3)
    demos = [_episode(rng) for _ in range(20)]
    finder = PhaseFinder(goal_dims=["block_x", "contact"]).fit(SPACE, demos)
    assert finder.phases_["contact-high"].space.names[:2] == ["contact", "block_x"]
    # one pick in all: a mode, but too few exits to tell each phase's state
    few = PhaseFinder(goal_dims=["block_x"]).fit(SPACE, [_episode(rng, picks=1)])
    assert len(few.phases_) == 1 and "too few" in few.report_["mode_rejected"]


SLIP_NAMES = ["hand_x", "hand_y", "contact", "block_x", "block_y", "block_z"]
SLIP_SPACE = StateSpace(SLIP_NAMES, [-2, -2, 0, -2, -2, 0], [2, 2, 1, 2, 2, 1])


def _slipping_episode(rng, picks=3, n=30, slips=2, fall=8):
    """Noisy data's picks: the hand reaches the block at rest on the table (height 0),
    lifts it (height 1) and carries it, but slips ``slips`` times on the way: contact
    lost for ``fall`` steps, the block falls and skids in the first half of them, and
    the hand follows it down to grip it again."""
    hand, block = rng.uniform(-1.5, 1.5, 2), rng.uniform(-1.5, 1.5, 2)
    rows = []
    for _ in range(picks):
        for s in np.linspace(0, 1, n):
            rows.append([*(hand + s * (block - hand)), 0.0, *block, 0.0])
        for _ in range(slips + 1):
            target = rng.uniform(-1.5, 1.5, 2)
            for s in np.linspace(0, 1, n // 2)[1:]:
                p = block + s * (target - block)
                rows.append([*p, 1.0, *p, 1.0])
            skid = np.clip(target + rng.uniform(-0.6, 0.6, 2), -1.8, 1.8)
            for s in np.linspace(0, 1, fall)[1:]:
                f = min(1.0, 2 * s)
                rows.append([*(target + s * (skid - target)), 0.0,
                             *(target + f * (skid - target)), 1.0 - f])
            hand, block = target, skid
        away = rng.uniform(-1.5, 1.5, 2)
        for s in np.linspace(0, 1, n // 2)[1:]:
            rows.append([*(block + s * (away - block)), 0.0, *block, 0.0])
        hand = away
    X = np.array(rows)
    return Demonstration(np.arange(len(X)) * 0.1, X, np.zeros((len(X), 1)))


def test_short_slips_leave_the_reach_in_the_blocks_frame_and_holding_its_height():
    """Most runs without contact are slips in which the block moves; most steps are
    reaches in which it rests. Still is the typical step's, so the reach stays relative
    to the block, and it keeps the block's height, which it holds and the carry does
    not. The carry's state is the goal's."""
    rng = np.random.default_rng(4)
    demos = [_slipping_episode(rng) for _ in range(30)]
    finder = PhaseFinder(goal_dims=["block_x", "block_y"]).fit(SLIP_SPACE, demos)
    reach = finder.phases_["contact-low"]
    assert {"hand_x-rel", "hand_y-rel", "block_z"} <= set(reach.space.names), reach.space.names
    assert finder.report_["phases"]["contact-low"]["held"] == ["block_z"]
    assert finder.phases_["contact-high"].space.names == ["contact", "block_x", "block_y"]
