import numpy as np
import pytest

from crowdskill.envs.block import BlockEnv
from crowdskill.gp import GPHyperparameters, LocalGP
from crowdskill.goals import Region
from crowdskill.library import KnowledgeLibrary
from crowdskill.mentors.block import pd_mentor, record
from crowdskill.synthesis import SkillController


def test_gp_recovers_a_known_function():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (400, 3))
    f = lambda X: np.stack([np.sin(X[:, 0]) * X[:, 1], np.cos(X[:, 2])], 1)
    Y = f(X) + 0.01 * rng.normal(size=(400, 2))
    h = GPHyperparameters.fit(X, Y, n_sample=300)
    gp = LocalGP(h).fit(X, Y)
    Xt = rng.uniform(-1.8, 1.8, (100, 3))
    P = np.array([gp.predict(x)[0] for x in Xt])
    assert np.sqrt(((P - f(Xt)) ** 2).mean()) < 0.05
    _, v_near = gp.predict(X[0])
    _, v_far = gp.predict(np.array([30.0, 30.0, 30.0]))
    assert v_near < 0.05 and v_far > 0.9


@pytest.fixture(scope="module")
def block_library():
    env = BlockEnv()
    rng = np.random.default_rng(0)
    lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                           segment_points=5)
    starts = []
    for i in range(60):
        a, b = rng.uniform(0.05, 0.95, 2)
        starts.append(a)
        lib.add(record(env, pd_mentor(b, kp=rng.uniform(3, 8), kd=rng.uniform(2, 4),
                                      noise=0.4, rng=rng), [a, 0.0], 100, seed=i))
    return env, lib


def _run(env, ctrl, start, goal, steps=300):
    env.reset(seed=1, options={"state": start, "goal": goal})
    ctrl.reset()
    for k in range(steps):
        _, _, term, _, _ = env.step(ctrl(env.state, k * env.dt))
        if term:
            return True, k
    return False, steps


def test_controller_reaches_a_goal_from_an_uncovered_start(block_library):
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal, replan_period=0.0)
    # every demonstration starts at rest; these starts move
    reached = [_run(env, ctrl, s, [0.8, 0.0])[0] for s in ([0.5, 0.4], [0.2, 0.2], [0.3, -0.3])]
    assert sum(reached) >= 2
    assert ctrl.replans > 10  # re-synthesis really happens: every control period here
    assert len(ctrl.resynth_phases) == len(ctrl.resynth_seconds) == ctrl.replans
    assert {p[0] for p in ctrl.resynth_phases} >= {"route"}


def test_resynthesis_phases_attribute_the_time_where_it_is_spent(block_library, monkeypatch):
    """On a clock that only the parts of a re-synthesis move, each by its own amount,
    every phase reads exactly its part's time (no wall clock: nothing here is timed)."""
    from types import SimpleNamespace

    import crowdskill.synthesis.controller as controller
    from crowdskill.bench.control_cmd import phase_report
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal, replan_period=0.0)
    now = [0.0]

    def takes(seconds, fn):
        def timed(*a, **k):
            now[0] += seconds
            return fn(*a, **k)
        return timed

    monkeypatch.setattr(controller, "time", SimpleNamespace(perf_counter=lambda: now[0]))
    monkeypatch.setattr(type(lib), "route_from_cell", takes(1000.0, type(lib).route_from_cell))
    monkeypatch.setattr(controller, "route_segments", takes(100.0, controller.route_segments))
    monkeypatch.setattr(ctrl, "rows", takes(10.0, ctrl.rows))
    monkeypatch.setattr(ctrl.gp, "fit", takes(1.0, ctrl.gp.fit))
    monkeypatch.setattr(ctrl.select, "fit", takes(0.125, ctrl.select.fit))
    _run(env, ctrl, [0.5, 0.4], [0.8, 0.0], steps=10)
    routed = [p for p in ctrl.resynth_phases if p[0] == "route"]
    assert routed and ctrl.replans == len(ctrl.resynth_phases)
    for p, whole in zip(ctrl.resynth_phases, ctrl.resynth_seconds):
        if p[0] == "route":
            assert p[1] in (1000.0, 2000.0) and p[2:] == (100.0, 10.0, 1.0, 0.125), p
        assert whole == sum(p[1:])
    rep = phase_report(ctrl.resynth_phases)
    assert rep["p99_made_of"]["median_ms"]["gp_fit"] == 1000.0
    assert rep["resyntheses"] == ctrl.replans == sum(rep["modes"].values())


def test_resynthesis_period_is_respected(block_library):
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal, replan_period=0.5)
    env.reset(seed=1, options={"state": [0.5, 0.4]})
    ctrl.reset()
    plans, last, prev = [], None, None
    for k in range(20):  # 1 s at 20 Hz: a plan 0.5 s after the last, or on leaving the route
        t = k * env.dt
        env.step(ctrl(env.state, t))
        d = ctrl.decision
        if d.replanned:
            periodic = last is None or t - last >= 0.5 - 1e-9
            assert periodic or d.cell not in prev.route_cells, (t, last)
            plans.append(t)
            last = t
        prev = d
    gaps = np.diff(plans)
    assert plans[0] == 0.0 and np.all(gaps <= 0.5 + 1e-9), plans  # never later than due
    assert np.isclose(gaps, 0.5).any() and len(plans) == ctrl.replans < 20, plans


def test_off_library_states_are_reported(block_library):
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal, replan_period=0.0)
    u = ctrl(np.array([0.5, 0.99]), 0.0)  # fast: no demonstration moved at 1 m/s
    d = ctrl.decision
    assert d.off_library and d.distance > ctrl.fallback_distance
    # farther than fallback_distance: not controlled along a route but steered toward
    # the nearest cell, which is slower (every demonstration's speed is below 0.99), so
    # the block must be decelerated
    assert d.mode == "approach" and d.target is None, d.mode
    assert lib.cell_states[d.cell][1] < 0.9
    assert u.shape == (1,) and u[0] < -0.5, u
    moving = lib.cell_states[np.argmax(np.abs(lib.cell_states[:, 1]) > 0.2)]
    u = ctrl(moving, 0.05)
    assert not ctrl.decision.off_library and ctrl.decision.mode == "route"
    assert ctrl.decision.route_cells and np.isfinite(ctrl.decision.variance)


def test_relative_dimension_targets_the_archived_change_not_another_mentors_value():
    """A dimension the skill does not depend on (the bottle's tool-frame yaw) differs
    between mentors by an arbitrary offset; the target there must be the state's own
    value plus the archived change, and the GP must not see its absolute value."""
    from crowdskill.demonstrations import Demonstration
    from crowdskill.space import StateSpace
    env = BlockEnv()
    base = env.state_space()
    space = StateSpace(["x", "v", "heading"], [*base.low, -200.0], [*base.high, 200.0])
    rng = np.random.default_rng(0)
    lib = KnowledgeLibrary(space, env.control_space(), cell_size=0.05, segment_points=5)
    for i in range(20):
        d = record(env, pd_mentor(0.8, kp=5.0, kd=3.0, noise=0.2, rng=rng),
                   [rng.uniform(0.1, 0.5), 0.0], 100, seed=i)
        heading = rng.uniform(-3, 3) + 0.5 * d.t  # each mentor's own offset, same drift
        lib.add(Demonstration(d.t, np.column_stack([d.states, heading]), d.controls))
    goal = Region(space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    state = np.array([0.3, 0.1, 9.0])  # a heading no mentor had (all were below 6)
    z = space.encode(state)
    rel = SkillController(lib, goal, relative=["heading"])
    rel(state, 0.0)
    step = (rel.decision.target - z)[2] * 400.0  # back to the heading's units
    assert rel.decision.mode == "route"
    assert 0.0 < step < 0.5 * env.dt * rel.lookahead * 2  # about the drift over lookahead steps
    plain = SkillController(lib, goal, hyper=rel.hyper)
    plain(state, 0.0)
    # without it the target pulls toward the other mentors' headings, against the drift
    assert (plain.decision.target - z)[2] < 0.0
    with pytest.raises(ValueError, match="relative"):
        SkillController(lib, goal, relative=["nope"])


def test_a_stalled_route_gives_way_to_another(block_library):
    """A robot that does not move (it cannot reproduce the archived motion) makes the
    route's first arc dearer after ``stall_seconds``, and the plan turns elsewhere."""
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal, stall_seconds=0.2)
    state = np.array([0.3, 0.0])
    firsts, costs = [], []
    for k in range(40):
        ctrl(state, k * 0.05)
        firsts.append(tuple(ctrl.decision.route_cells[:2]))
        costs.append(ctrl.decision.route_cost)
    assert len(set(firsts)) > 1
    assert max(costs) > costs[0]
    moving = SkillController(lib, goal, hyper=ctrl.hyper)  # off by default
    for k in range(40):
        moving(state, k * 0.05)
    assert moving.decision.route_cells[:2] == list(firsts[0])


def test_the_same_start_gives_the_same_episode(block_library):
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    # the fallback subsamples its data at random: reset() must restart that too
    ctrl = SkillController(lib, goal, fallback_distance=0.0, max_points=20)
    runs = []
    for _ in range(2):
        env.reset(seed=1, options={"state": [0.5, 0.9], "goal": [0.8, 0.0]})
        ctrl.reset()
        us = []
        for k in range(30):
            us.append(ctrl(env.state, k * env.dt))
            env.step(us[-1])
        runs.append(np.array(us))
    assert np.array_equal(runs[0], runs[1])


def test_targets_skip_a_mentors_pause():
    """Mentors who wait before they push leave archived points whose future is where
    they are; with ``min_step`` the target comes from a point that moves."""
    from crowdskill.demonstrations import Demonstration
    env = BlockEnv()
    rng = np.random.default_rng(0)
    lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                           segment_points=5)
    n = 30
    for i in range(20):
        d = record(env, pd_mentor(0.8, kp=5.0, kd=3.0, noise=0.2, rng=rng), [0.3, 0.0], 100,
                   seed=i)
        lib.add(Demonstration(np.concatenate([np.arange(n) * env.dt, d.t + n * env.dt]),
                              np.vstack([np.repeat(d.states[:1], n, 0), d.states]),
                              np.vstack([np.zeros((n, d.controls.shape[1])), d.controls])))
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    state = np.array([0.3, 0.0])
    z = lib.space.encode(state)
    still = SkillController(lib, goal)
    still(state, 0.0)
    moving = SkillController(lib, goal, min_step=0.01, hyper=still.hyper)
    moving(state, 0.0)
    assert still.decision.mode == moving.decision.mode == "route"
    assert np.linalg.norm(still.decision.target - z) < 1e-6
    assert np.linalg.norm(moving.decision.target - z) >= 0.01


def test_partition_ensemble_plays_the_median_route_and_resynthesizes_in_turn(block_library):
    from crowdskill.ensemble import PartitionEnsemble
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ens = PartitionEnsemble.from_library(lib, goal, partitions=3, seed=0)
    libs = ens.libraries
    # the same data in other orders: other partitions of the same size
    assert {l.stats()["demonstrations"] for l in libs} == {lib.stats()["demonstrations"]}
    assert len({l.n_cells for l in libs}) > 1 or not all(
        np.array_equal(libs[0].cell_states, l.cell_states) for l in libs[1:])
    assert all(m.hyper is ens.hyper for m in ens.members_)
    env.reset(seed=1, options={"state": [0.3, 0.0]})
    ens.reset()
    x = env.state
    checked = 0
    for k in range(40):
        u = ens(x, k * env.dt)
        costs = [m.decision.route_cost if m.decision.mode == "route" else np.inf
                 for m in ens.members_]
        routed = sorted(c for c in costs if np.isfinite(c))
        if len(routed) == 3:  # the played member's route cost is the median
            assert ens.decision.route_cost == routed[1]
            checked += 1
        x, *_ = env.step(u)
        x = env.state
    assert checked >= 10  # all three routed often enough for the rule to be seen
    periodic = [m.replans for m in ens.members_]
    assert all(p >= 40 // 3 for p in periodic) and sum(periodic) < 3 * 40
    with pytest.raises(ValueError, match="one cell size"):
        PartitionEnsemble([lib, lib.rebuild(cell_size=0.07)], goal)


def test_open_loop_route_plays_the_first_route_by_time_whatever_the_state(block_library):
    from crowdskill.baselines import OpenLoopRoute
    env, lib = block_library
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    pol = OpenLoopRoute(SkillController(lib, goal, replan_period=np.inf))
    pol.reset()
    pol(np.array([0.3, 0.0]), 0.0)
    route = pol.controller.route
    assert route is not None and len(route.t) > 3
    dt = route.t[2] - route.t[1]
    # the state is ignored from now on: any state gets the route's control at that time
    for k, x in [(1, [0.9, 0.5]), (2, [0.1, -0.5])]:
        t = route.t[k] + 0.25 * dt
        np.testing.assert_array_equal(pol(np.array(x), t), route.controls[k])
        assert pol.decision.mode == "open-loop"
    assert pol.controller.replans == 1
    np.testing.assert_array_equal(pol(np.array([0.5, 0.0]), route.t[-1] + 1.0),
                                  np.zeros(lib.controls.dim))
    with pytest.raises(ValueError, match="OpenLoopRoute"):
        SkillController(lib, goal, replan_period=None)


def test_reachability_follows_a_library_that_grows_under_the_controller():
    # self-practice adds the robot's attempts to the library a controller runs on: the
    # cost to go must cover the new cells (it once kept the old size: IndexError)
    from crowdskill.synthesis.recovery import Reachability
    env = BlockEnv()
    rng = np.random.default_rng(3)
    lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                           segment_points=5)
    for i in range(6):
        lib.add(record(env, pd_mentor(0.8, kp=5, kd=3, noise=0.2, rng=rng), [0.2, 0.0], 100,
                       seed=i))
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    reach = Reachability(lib, lib.target_cells(goal))
    assert len(reach.cost_to_go()) == lib.n_cells
    before = lib.n_cells
    lib.add(record(env, pd_mentor(0.1, kp=5, kd=3, noise=0.2, rng=rng), [0.9, 0.0], 100, seed=9))
    assert lib.n_cells > before
    assert len(reach.cost_to_go()) == lib.n_cells
    new = lib.n_cells - 1
    assert reach.nearest(new) is not None  # the new cell has a way to the goal


def _plane_library(pause_at=None, n=12, seed=0):
    """A 2-D point (x += 0.01 u per step) crossing the unit square along y = 0.5, noisy
    controls; ``pause_at``: every mentor rests there for 30 steps on the way."""
    from crowdskill.demonstrations import Demonstration
    from crowdskill.space import StateSpace
    rng = np.random.default_rng(seed)
    space = StateSpace(["x", "y"], [0.0, 0.0], [1.0, 1.0])
    controls = StateSpace(["ux", "uy"], [-1.0, -1.0], [1.0, 1.0])
    lib = KnowledgeLibrary(space, controls, cell_size=0.05, segment_points=5)
    for i in range(n):
        x = np.array([0.1, 0.5 + 0.01 * rng.uniform(-1, 1)])
        X, U = [], []
        while x[0] < 0.9:
            resting = pause_at is not None and abs(x[0] - pause_at) < 0.006 and len(X) < 200 \
                and sum(np.allclose(a, x) for a in X[-30:]) < 30
            u = np.zeros(2) if resting else np.clip([1.0, 0.0] + 0.3 * rng.normal(size=2), -1, 1)
            X.append(x.copy())
            U.append(u)
            x = x + 0.01 * u
        lib.add(Demonstration(0.1 * np.arange(len(X)), np.array(X), np.array(U)))
    return lib


def _plane_goal(lib, centre, r):
    c = np.asarray(centre, float)
    return Region(lib.space, {"x": (c[0] - r, c[0] + r), "y": (c[1] - r, c[1] + r)},
                  predicate=lambda S: ((S[:, :2] - c) ** 2).sum(1) <= r * r)


def _plane_run(lib, goal, start, steps=150):
    ctrl = SkillController(lib, goal, min_step=0.005)
    x = np.asarray(start, float)
    ctrl.reset(x)
    for k in range(steps):
        x = np.clip(x + 0.01 * ctrl(x, 0.1 * k), 0.0, 1.0)
        if goal.contains(x)[0]:
            return True, ctrl
    return False, ctrl


def test_a_goal_smaller_than_a_cell_still_has_cells_and_is_reached():
    """A goal region that holds no cell centre and no archived segment's end (the
    pointmaze's goal circle is about a cell wide) is still accepted by the cells around
    it, and the controller reaches it from most starts (four libraries, five starts
    each; without the cells around it no start reaches it). One rollout alone is not a
    test: the mentors' data only ever move right at full speed, so a start's path decides
    whether the point can still turn into a goal 1/6 of a cell wide (library 0 from
    y = 0.5 reached it at 7e1d191 and misses it since the cheapest-cell rule, which
    reaches it from other starts)."""
    reached = 0
    for seed in range(4):
        lib = _plane_library(seed=seed)
        r = 0.008
        ends = np.vstack([s.states[[0, -1]] for s in lib.segments()] + [lib.cell_states])
        xs = np.linspace(0.35, 0.65, 301)
        gap = [np.min(np.linalg.norm(ends - [x, 0.5], axis=1)) for x in xs]
        centre = [xs[int(np.argmax(gap))], 0.5]
        assert max(gap) > r  # no centre, no segment end in the goal
        goal = _plane_goal(lib, centre, r)
        cells = lib.target_cells(goal)
        assert len(cells) and np.all(
            np.linalg.norm(lib.cell_states[cells] - centre, axis=1) < 0.1)
        reached += sum(_plane_run(lib, goal, [0.15, y])[0] for y in np.linspace(0.48, 0.52, 5))
    assert reached >= 15, reached


def test_in_a_goal_cell_but_outside_the_goal_the_controller_moves_in():
    """Where every mentor rested inside the goal, the motions that keep the goal are at
    rest; a state in the goal's cell but outside the goal must still be moved in, not
    held where it is."""
    lib = _plane_library(pause_at=0.5)
    goal = _plane_goal(lib, [0.5, 0.5], 0.008)
    cell = int(lib.target_cells(goal)[0])
    state = lib.cell_states[cell] + [-0.02, 0.0]
    assert not goal.contains(state)[0]
    ctrl = SkillController(lib, goal, min_step=0.005)
    ctrl.reset(state)
    ctrl(state, 0.0)
    assert ctrl.decision.mode == "hold"
    step = ctrl.decision.target - lib.space.encode(state)
    assert step[0] > 0.005  # toward the goal, as far as the local data move
    reached, ctrl = _plane_run(lib, goal, state)
    assert reached, ctrl.decision


def test_a_holding_target_closes_hold_pull_of_the_gap_to_the_archived_state():
    """Holding, the target is an archived motion made from the state's own position
    plus ``hold_pull`` of the way to the archived state it started from: 1 gives the
    archived state's own future, 0 the motion alone."""
    from crowdskill.space import StateSpace
    from crowdskill.synthesis.targets import TargetSelector
    space = StateSpace(["a", "b"], [0.0, 0.0], [1.0, 1.0])
    goal = Region(space, {"a": (0.0, 1.0), "b": (0.0, 1.0)})
    rows = np.array([[0.50, 0.50, 0.01, 0.00],    # [z, dz]
                     [0.60, 0.40, -0.02, 0.01]])
    z = np.array([0.40, 0.45])
    for pull in (0.0, 0.3, 1.0):
        sel = TargetSelector(space, goal, np.zeros(2, bool), hold_pull=pull).fit(
            rows, holding=True)
        t = sel(z)
        wanted = [z + r[2:] + pull * (r[:2] - z) for r in rows]
        centre = np.array([0.5, 0.5])
        best = min(wanted, key=lambda w: ((w - centre) ** 2).sum())
        step = np.clip(best - z, -np.abs(rows[:, 2:]).max(0), np.abs(rows[:, 2:]).max(0))
        assert np.allclose(t, z + step)
    assert not np.allclose(
        TargetSelector(space, goal, np.zeros(2, bool), hold_pull=0.0).fit(rows, True)(z),
        TargetSelector(space, goal, np.zeros(2, bool), hold_pull=1.0).fit(rows, True)(z))
    with pytest.raises(ValueError, match="hold_pull"):
        TargetSelector(space, goal, np.zeros(2, bool), hold_pull=1.5)
    # in a goal cell but outside the region: hold_pull of the way to the demonstrated
    # state in the region nearest its centre
    small = Region(space, {"a": (0.45, 0.55), "b": (0.45, 0.55)})
    rows_in = np.array([[0.50, 0.50, 0.01, 0.00], [0.40, 0.40, 0.02, 0.03]])  # one ends inside
    z = np.array([0.60, 0.58])
    f = rows_in[0, :2] + rows_in[0, 2:]
    for pull in (0.3, 1.0):
        sel = TargetSelector(space, small, np.zeros(2, bool), hold_pull=pull).fit(
            rows_in, holding=True)
        lim = np.abs(rows_in[:, 2:]).max(0)
        assert np.allclose(sel(z), z + np.clip(pull * (f - z), -lim, lim))


def test_outside_the_goal_the_target_is_its_centre_where_the_region_bounds_it():
    """At the goal but outside the region, the target is the region's centre in the
    dimensions it bounds (a demonstrated state on the region's edge, where the local
    data only graze it, held the point just outside) and the demonstrated in-goal
    state in the others."""
    from crowdskill.space import StateSpace
    from crowdskill.synthesis.targets import TargetSelector
    space = StateSpace(["a", "b", "c"], [0.0] * 3, [1.0] * 3)
    goal = Region(space, {"a": (0.4, 0.6), "b": (0.4, 0.6)})
    # one archived motion ends inside, on the region's edge (a = 0.59), with c = 0.8
    rows = np.array([[0.70, 0.50, 0.75, -0.11, 0.0, 0.05],
                     [0.90, 0.90, 0.20, 0.20, 0.20, 0.20]])
    z = np.array([0.72, 0.55, 0.70])
    sel = TargetSelector(space, goal, np.zeros(3, bool), hold_pull=1.0).fit(rows, True)
    assert np.allclose(sel(z), [0.52, 0.50, 0.80])  # the centre in a (clipped), b; c: 0.8
    half = TargetSelector(space, goal, np.zeros(3, bool), hold_pull=0.5).fit(rows, True)
    assert np.allclose(half(z), [0.61, 0.525, 0.75])


def test_a_state_a_goal_cell_could_hold_is_at_the_goal():
    """A state whose nearest cell is not a goal cell but which lies within t of a goal
    cell's centre holds (toward the goal) instead of following its own cell's route:
    the cells between a goal cell and the goal region may have no motion into it, and
    their routes lead back, which made a hold step and a route step undo each other."""
    lib = _plane_library()
    goal = _plane_goal(lib, [0.5, 0.5], 0.008)
    targets = set(lib.target_cells(goal).tolist())
    C = lib.cell_states
    t = lib.cell_size
    pair = None
    for a in targets:  # b before the goal: the data lead from it to the goal
        for b in range(len(C)):
            if (b not in targets and C[b, 0] < C[a, 0] < 0.5
                    and np.linalg.norm(C[a] - C[b]) < 1.8 * t):
                pair = (a, b)
    assert pair is not None
    a, b = pair
    state = C[a] + 0.55 * (C[b] - C[a])
    cell, dist = lib.locate(state)
    assert cell not in targets and np.linalg.norm(state - C[a]) <= t
    ctrl = SkillController(lib, goal, min_step=0.005)
    ctrl.reset(state)
    ctrl(state, 0.0)
    assert ctrl.decision.mode == "hold", ctrl.decision
    assert (ctrl.decision.target - state)[0] > 0  # toward the goal
    reached, _ = _plane_run(lib, goal, state)
    assert reached
    far = C[b] + 0.5 * (C[b] - C[a])  # farther out: no goal cell within t
    far = far if np.min(np.linalg.norm(C[list(targets)] - far, axis=1)) > t else C[b] - [t, 0]
    assert np.min(np.linalg.norm(C[list(targets)] - far, axis=1)) > t
    ctrl.reset(far)
    ctrl(far, 0.0)
    assert ctrl.decision.mode == "route"


def test_a_state_plans_from_the_cheapest_cell_that_could_hold_it():
    """Which of two nearby cells a state falls in must not decide its plan: between two
    cells within t, the controller plans from the one with the cheaper route (two
    neighbouring cells whose routes point opposite ways sent the point back and forth,
    each step landing in the other's cell); a state no cheaper cell could hold plans
    from its own cell."""
    lib = _plane_library()
    goal = _plane_goal(lib, [0.7, 0.5], 0.02)
    C, t = lib.cell_states, lib.cell_size
    ctrl = SkillController(lib, goal, min_step=0.005)
    ctg = ctrl.cost_to_go()
    targets = set(lib.target_cells(goal).tolist())
    found = None
    for b in range(len(C)):
        if b in targets or not np.isfinite(ctg[b]):
            continue
        for a in lib.index.neighbours(b):
            if a not in targets and ctg[a] < ctg[b] and np.linalg.norm(C[a] - C[b]) < 1.6 * t:
                found = (int(a), b)
                break
        if found:
            break
    assert found is not None
    a, b = found
    state = C[b] + 0.45 * (C[a] - C[b])  # nearest to b, within t of a
    cell, _ = lib.locate(state)
    assert cell == b and np.linalg.norm(state - C[a]) <= t
    ctrl.reset(state)
    ctrl(state, 0.0)
    assert ctrl.decision.mode == "route"
    assert ctrl.route.cells[0] == a, (ctrl.route.cells[:3], a, b)
    # at b's own centre no other cell lies within t of the state unless it is cheaper
    ctrl.reset(C[b])
    ctrl(C[b], 0.0)
    rivals = [c for c in lib.index.neighbours(b)
              if np.linalg.norm(C[c] - C[b]) <= t and ctg[c] < ctg[b]]
    assert ctrl.route.cells[0] == (min(rivals, key=lambda c: ctg[c]) if rivals else b)
    reached, _ = _plane_run(lib, goal, state, steps=300)
    assert reached


def _passing_library():
    """Cells 0-7 along y = 0.5, 0.11 apart (t = 0.045), archived motion eastward only; a
    second mentor's cells 8-14 along y = 0.46, halfway between them, archived motion
    westward only, turning back into cell 0 at the end. Halfway along the eastward
    motion from cell 3 to cell 4 the state is nearest cell 11, whose route runs west."""
    from crowdskill.demonstrations import Demonstration
    from crowdskill.space import StateSpace

    def line(a, b, n):  # n steps of x += 0.01 u
        a, b = np.asarray(a, float), np.asarray(b, float)
        X = a + (b - a) * np.arange(n + 1)[:, None] / n
        return X, np.repeat(((b - a) / n / 0.01)[None], n + 1, 0)

    lib = KnowledgeLibrary(StateSpace(["x", "y"], [0.0, 0.0], [1.0, 1.0]),
                           StateSpace(["ux", "uy"], [-1.0, -1.0], [1.0, 1.0]),
                           cell_size=0.045, segment_points=11)
    for X, U in (line([0.1, 0.5], [0.9, 0.5], 80), line([0.815, 0.46], [0.155, 0.46], 66),
                 line([0.155, 0.46], [0.1, 0.5], 10)):
        lib.add(Demonstration(0.1 * np.arange(len(X)), X, U))
    return lib


def test_a_plan_keeps_its_route_while_the_state_follows_the_routes_motion():
    """Consecutive route cells lie up to ~2t apart, and halfway along the archived motion
    between them the state may be nearest a third cell whose own motions lead back
    (found on OGBench's giant maze, tuning data). Planned from that cell, the point
    turns back. A state on the route's archived motion keeps planning from the route
    (the old rule, cells within t only, planned west from cell 11 and never arrived); a
    fresh episode at the same state has no route to follow and plans from cell 11."""
    lib = _passing_library()
    C = lib.cell_states
    np.testing.assert_allclose(C[[3, 4, 11]], [[0.43, 0.5], [0.54, 0.5], [0.485, 0.46]],
                               atol=1e-9)
    goal = _plane_goal(lib, [0.9, 0.5], 0.02)
    ctrl = SkillController(lib, goal, min_step=0.005)
    x = np.array([0.485, 0.5])
    assert lib.locate(x)[0] == 11 and np.linalg.norm(C[[3, 4]] - x, axis=1).min() > 0.045
    ctrl.reset(C[3])
    ctrl(C[3], 0.0)
    assert ctrl.route.cells[:2] == [3, 4]
    ctrl(x, 0.1)
    assert ctrl.route.cells[:2] == [3, 4]
    ctrl.reset(x)
    ctrl(x, 0.0)
    assert ctrl.route.cells[0] == 11
    reached, _ = _plane_run(lib, goal, C[3], steps=150)
    assert reached


def test_a_goals_cells_are_the_segments_through_it_also_after_an_add():
    """A goal's cells: centres within t of its box, and the first and last cells of the
    segments that pass through or end in it, computed here segment by segment; a
    demonstration added later counts at once, even where only its segment's points
    (no cell centre) lie in the goal."""
    from crowdskill.demonstrations import Demonstration
    lib = _plane_library()

    def expected(goal):
        C = lib.cell_states
        hit = set(np.flatnonzero(goal.contains(C))) | set(
            np.flatnonzero(goal.distance(C) <= lib.cell_size))
        for s in lib.segments():
            inside = goal.contains(s.states)
            hit |= {s.src} if inside.any() else set()
            hit |= {s.dst} if inside[-1] else set()
        return sorted(int(c) for c in hit)

    goal = _plane_goal(lib, [0.5, 0.5], 0.02)
    assert lib.target_cells(goal).tolist() == expected(goal) and len(expected(goal)) > 2
    # up the square at x = 0.3, far from the others, 0.04 a step: a segment's middle
    # point is two steps (0.08 > t) from the cells at its ends
    y = np.arange(0.6, 0.97, 0.04)
    lib.add(Demonstration(0.1 * np.arange(len(y)), np.column_stack([np.full(len(y), 0.3), y]),
                          np.tile([0.0, 1.0], (len(y), 1))))
    new = [s for s in lib.segments() if np.allclose(s.states[:, 0], 0.3) and len(s.states) >= 5]
    mid = new[0].states[len(new[0].states) // 2]
    tiny = _plane_goal(lib, mid, 0.003)
    assert np.min(np.linalg.norm(lib.cell_states - mid, axis=1)) > lib.cell_size + 0.003
    assert lib.target_cells(tiny).tolist() == expected(tiny) == [new[0].src]


def _inverted_pendulum_crowd(n=30, seed=0):
    """A linearised inverted pendulum (theta rad, omega rad/s; dt 0.02 s, torque +-1)
    and a crowd of noisy balancers who each give up after a few seconds: every
    demonstration falls."""
    from crowdskill.demonstrations import Demonstration
    from crowdskill.space import StateSpace
    F = np.array([[1.0, 0.02], [0.2, 1.0]])
    B = np.array([0.0, 0.04])
    space = StateSpace(["theta", "omega"], [-0.6, -3.0], [0.6, 3.0], tolerance=1.0)
    controls = StateSpace(["torque"], [-1.0], [1.0])
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n):
        x = rng.uniform(-0.03, 0.03, 2)
        quit_at, gain = int(rng.integers(100, 250)), rng.uniform(0.6, 1.4)
        X, U = [], []
        for k in range(300):
            u = -gain * (8.0 * x[0] + 2.0 * x[1]) if k < quit_at else 0.0
            u = float(np.clip(u + 0.3 * rng.normal(), -1, 1))
            X.append(x.copy()), U.append([u])
            x = F @ x + B * u
            if abs(x[0]) > 0.5:
                break
        demos.append(Demonstration(np.arange(len(X)) * 0.02, np.array(X), np.array(U),
                                   mentor=f"m{i % 5}", outcome="failure"))
    return F, B, space, controls, demos


def test_the_model_control_balances_what_the_inverse_gp_cannot():
    """control="model" holds an unstable system at the goal from a crowd in which every
    demonstration falls (an LQR on the model of the near-upright transitions); the
    paper's inverse GP on the same library lets it fall."""
    F, B, space, controls, demos = _inverted_pendulum_crowd()
    lib = KnowledgeLibrary(space, controls, cell_size=0.05, segment_points=5)
    lib.add_many(demos)
    goal = Region(space, {"theta": (-0.02, 0.02), "omega": (-0.1, 0.1)}, name="upright")

    def upright_steps(ctrl, start):
        ctrl.reset()
        x = np.array(start, float)
        for k in range(500):
            x = F @ x + B * float(ctrl(x, k * 0.02)[0])
            if abs(x[0]) > 0.5:
                return k
        return 500

    starts = [[0.08, 0.0], [-0.06, 0.2], [0.05, -0.3]]   # outside every demo's start
    model = SkillController(lib, goal, control="model", seed=0)
    gp = SkillController(lib, goal, hyper=model.hyper, seed=0)
    assert [upright_steps(model, s) for s in starts] == [500, 500, 500]
    assert model.decision.mode == "hold" and np.isfinite(model.decision.regulation_cost)
    assert min(upright_steps(gp, s) for s in starts) < 500
    with pytest.raises(ValueError, match="control"):
        SkillController(lib, goal, control="mpc")
