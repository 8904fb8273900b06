"""Events found in the data: lights out on a chain of three switches, pressed by a point
effector whose gripper must be closed to press, and the controller that solves it."""
import itertools

import numpy as np
import pytest

from crowdskill.cells import segment_scale
from crowdskill.demonstrations import Demonstration
from crowdskill.event_finder import EventFinder
from crowdskill.library import KnowledgeLibrary
from crowdskill.space import StateSpace
from crowdskill.synthesis import EventController

NAMES = ["x", "y", "z", "grip", "spin", "light_0", "light_1", "light_2"]
SPACE = StateSpace(NAMES, [-2, -2, 0, 0, -1, 0, 0, 0], [2, 2, 1.5, 1, 1, 1, 1, 1])
CONTROLS = StateSpace(["dx", "dy", "dz", "dgrip"], [-1] * 4, [1] * 4)
SWITCHES = np.array([[-1.0, 0.0], [0.0, 0.5], [1.0, 0.0]])
DT, SPEED, PRESS_Z = 0.1, 0.1, 0.3


class Lights:
    """A switch toggles, with its neighbours on the chain, when the effector comes down
    through ``PRESS_Z`` within 0.2 of it with the gripper closed (above one half);
    ``spin`` is noise the effector cannot move."""

    def __init__(self, rng, lights=(0, 0, 0), grip=0.0):
        self.rng = rng
        self.s = np.array([*rng.uniform(-1.5, 1.5, 2), 1.0, grip, 0.0, *lights], float)

    def step(self, u):
        u = np.clip(u, -1, 1)
        before = self.s[2]
        self.s[:3] = np.clip(self.s[:3] + SPEED * u[:3], [-2, -2, 0], [2, 2, 1.5])
        self.s[3] = np.clip(self.s[3] + 0.05 * u[3], 0, 1)
        self.s[4] = self.rng.uniform(-1, 1)
        near = np.linalg.norm(SWITCHES - self.s[:2], axis=1) < 0.2
        if before >= PRESS_Z > self.s[2] and self.s[3] > 0.5 and near.any():
            i = int(np.argmax(near))
            for j in (i - 1, i, i + 1):
                if 0 <= j < 3:
                    self.s[5 + j] = 1 - self.s[5 + j]
        return self.s.copy()


def _oracle_episode(rng, presses=10):
    """Press random switches: over at z = 1, down, up; the gripper commanded closed
    throughout (it closes on the way to the first)."""
    world = Lights(rng, lights=rng.integers(0, 2, 3))
    X, U = [world.s.copy()], []

    def go(u):
        U.append(u)
        X.append(world.step(u))

    for _ in range(presses):
        target = SWITCHES[rng.integers(3)]
        for goal_z in (1.0, 1.0, 0.1, 1.0):
            for _ in range(60):
                p = world.s[:3]
                want = np.r_[target, goal_z] if goal_z < 1 or np.allclose(p[:2], target, atol=0.02) \
                    else np.r_[target, 1.0]
                d = (want - p) / SPEED
                if goal_z == 1.0 and np.abs(d).max() < 0.2:
                    break
                if goal_z < 1 and p[2] <= goal_z + 0.02:
                    break
                go(np.r_[np.clip(d + rng.normal(0, 0.05, 3), -1, 1), 1.0])
    U.append(np.zeros(4))
    return Demonstration(np.arange(len(X)) * DT, np.array(X), np.array(U))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    demos = [_oracle_episode(rng) for _ in range(60)]
    finder = EventFinder(goal_dims=["light_0", "light_1", "light_2"]).fit(SPACE, demos)
    return finder, demos


def test_each_kind_is_one_switchs_toggle_and_the_skill_is_where_it_happens(data):
    finder, _ = data
    r = finder.report_
    assert sorted(tuple(k["changes"]) for k in r["kinds"]) == [
        ("light_0", "light_1"), ("light_0", "light_1", "light_2"), ("light_1", "light_2")]
    # where a press happens tells x, y and z; the gripper the data keep closed is held;
    # the noise and the lights are not the skill's
    assert r["skill_dims"] == ["x", "y", "z", "grip"] and r["held_dims"] == ["grip"]
    for k in r["kinds"]:
        i = {("light_0", "light_1"): 0, ("light_0", "light_1", "light_2"): 1,
             ("light_1", "light_2"): 2}[tuple(k["changes"])]
        assert np.allclose(k["at"][:2], SWITCHES[i], atol=0.1)
        assert k["at"][2] < PRESS_Z


def test_fewest_events_match_a_brute_force_search(data):
    model = data[0].model_
    toggles = [np.array(e) for e in model.effects]
    for start, goal in itertools.product(range(8), repeat=2):
        # presses commute and a second press undoes the first: a subset of the kinds
        best = min(len(sub) for n in range(4) for sub in itertools.combinations(range(3), n)
                   if _apply(start, [toggles[k] for k in sub]) == goal)
        assert model.distances(goal)[start] == best
        for k in model.kinds_toward(start, goal):
            assert model.distances(goal)[_apply(start, [toggles[k]])] == best - 1


def _apply(config, effects):
    bits = np.array([(config >> i) & 1 for i in range(3)])
    for e in effects:
        bits = (bits + e) % 2
    return int(bits @ [1, 2, 4])


def test_each_piece_ends_in_its_own_event_and_holds_no_other(data):
    finder, demos = data
    model = finder.model_
    for d in demos[:10]:
        for a, b, kind in model.pieces(d.states):
            L = d.states[a:b + 1, 5:]
            changed = np.flatnonzero((L[1:] != L[:-1]).any(1))
            assert list(changed) == [len(L) - 2]   # one event, at the piece's end
            assert np.array_equal((L[-1] - L[-2]) % 2, model.effects[kind])
    per = finder.phases_.demonstrations(demos)
    assert sorted(per) == ["event-0", "event-1", "event-2"]
    assert all(d.states.shape[1] == 4 for v in per.values() for d in v)


def test_goal_dimensions_that_are_not_discrete_are_refused(data):
    _, demos = data
    with pytest.raises(ValueError, match="not discrete"):
        EventFinder(goal_dims=["x"]).fit(SPACE, demos)
    with pytest.raises(ValueError, match="not dimensions"):
        EventFinder(goal_dims=["lamp"]).fit(SPACE, demos)


def test_the_controller_presses_three_switches_to_light_the_middle_one(data):
    """0 0 0 to 0 1 0 takes all three presses (no fewer); the gripper starts open and
    must be closed first, as the data did."""
    finder, demos = data
    per = finder.phases_.demonstrations(demos)
    libs = {}
    for ph in finder.phases_:
        sample = [d.states for d in per[ph.name]]
        lib = KnowledgeLibrary(ph.space, CONTROLS, segment_points=5,
                               cell_size=0.5 * segment_scale(ph.space, sample, 5))
        lib.add_many(per[ph.name])
        libs[ph.name] = lib
    model = finder.model_
    goal = np.array([0, 0, 0, 0, 0, 0, 1, 0], float)
    assert model.distances(model.configuration(goal))[0] == 3
    pol = EventController(model, finder.phases_, libs, seed=0)
    pol.set_goal(goal)
    solved = 0
    for seed in range(3):
        world = Lights(np.random.default_rng(100 + seed))
        pol.reset(world.s)
        s = world.s.copy()
        for k in range(600):
            s = world.step(pol(s, k * DT))
            if model.configuration(s) == model.configuration(goal):
                solved += 1
                break
    assert solved == 3
