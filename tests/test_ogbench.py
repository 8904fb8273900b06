"""OGBench's pointmaze end to end: our recipe's dataset loads with OGBench's own loader,
the library reads it through the one add path, and the official tasks are solved."""
import json

import numpy as np
import pytest

from crowdskill.cli import main
from crowdskill.demonstrations import DemonstrationError
from crowdskill.goals import Region
from crowdskill.envs.ogbench import OGBenchTask, grid_distances, is_hallway
from crowdskill.jobs import ogbench_data

NAME = "pointmaze-medium-stitch-v0"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("og")
    ogbench_data.write(out, NAME, episodes=1000, seed=3)
    return out / f"{NAME}.npz"


def test_generated_dataset_loads_with_ogbench_and_follows_the_recipe(dataset):
    import ogbench
    env, train, val = ogbench.make_env_and_datasets(NAME, dataset_path=str(dataset))
    assert train["observations"].shape == (1000 * 201 - 1000, 2)  # OGBench drops last rows
    assert len(val["observations"]) == 100 * 200
    raw = np.load(dataset)
    eps = ogbench_data.episodes_of(raw)
    assert len(eps) == 1000 and all(b - a == 201 for a, b in eps)
    assert raw["terminals"].sum() == 1000 and raw["terminals"][200] == 1
    # steps of 0.2 per unit of command, commands in [-1, 1]
    A = raw["actions"]
    assert np.abs(A).max() <= 1.0 and (np.abs(A) == 1.0).mean() > 0.05  # clipped noise
    task = OGBenchTask(NAME)
    u = env.unwrapped
    X = raw["observations"]
    a, b = eps[0]
    start = u.xy_to_ij(X[a])
    # a stitch episode heads for a cell exactly 4 search steps away and gets there
    far = [grid_distances(task.maze_map, start)[u.xy_to_ij(x)] for x in X[a:b]]
    assert max(far) == 4 and far[-1] >= 3


def test_generation_reproduces_byte_for_byte(tmp_path):
    a = ogbench_data.generate(NAME, episodes=20, seed=5)
    b = ogbench_data.generate(NAME, episodes=20, seed=5)
    c = ogbench_data.generate(NAME, episodes=20, seed=6)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["observations"], c["observations"])


def test_a_stopped_generation_goes_on_to_the_same_files(tmp_path, monkeypatch):
    """The cube's official size is hours: a run stopped midway (here an error after
    1,500 rows, inside a part) leaves its finished parts, and the same command started
    again makes the rest and writes the files a run that never stopped writes, byte for
    byte; the parts are then removed. A part of another run is refused."""
    monkeypatch.setattr(ogbench_data, "CHUNK_STEPS", 402)  # two stitch episodes a part
    ogbench_data.write(tmp_path / "whole", NAME, episodes=12, seed=4)
    record, rows = ogbench_data._record, []

    def failing(*a):
        rows.append(1)
        if len(rows) > 1500:
            raise KeyboardInterrupt
        record(*a)

    monkeypatch.setattr(ogbench_data, "_record", failing)
    with pytest.raises(KeyboardInterrupt):
        ogbench_data.write(tmp_path / "stopped", NAME, episodes=12, seed=4)
    parts = tmp_path / "stopped" / f".{NAME}.parts"
    assert len(list(parts.glob("train-*.npz"))) == 3  # 7 episodes made, 6 kept
    monkeypatch.setattr(ogbench_data, "_record", record)
    with pytest.raises(ValueError, match="another run"):
        ogbench_data.write(tmp_path / "stopped", NAME, episodes=12, seed=5)
    rows.clear()

    def counted(*a):
        rows.append(1)
        record(*a)

    monkeypatch.setattr(ogbench_data, "_record", counted)
    ogbench_data.write(tmp_path / "stopped", NAME, episodes=12, seed=4)
    assert len(rows) == (12 - 6 + 1) * 201  # the 6 training episodes left, then val's 1
    for f in (f"{NAME}.npz", f"{NAME}-val.npz"):
        assert (tmp_path / "stopped" / f).read_bytes() == (tmp_path / "whole" / f).read_bytes()
    assert not parts.exists()


ROBOT_QPOS = 14  # the arm's six joints and the gripper's eight come first in qpos


@pytest.mark.parametrize("name", ["cube-single-noisy-v0", "cube-double-play-v0", "scene-play-v0",
                                  "puzzle-3x3-play-v0", "puzzle-4x4-play-v0"])
def test_the_manipulation_suite_by_its_recipe_loads_with_ogbench_and_moves_its_objects(
        tmp_path, name):
    """Each manipulation dataset by the published recipe (one episode here): OGBench's
    loader reads it at the environment's own sizes, and the oracles, task after task,
    move the objects (cubes, buttons, drawer, window) that the arm is there to move."""
    import ogbench
    ogbench_data.write(tmp_path, name, episodes=1, seed=3)
    env, train, _ = ogbench.make_env_and_datasets(name, dataset_path=str(tmp_path / f"{name}.npz"))
    assert train["observations"].shape == (1000, env.observation_space.shape[0])
    assert train["actions"].shape == (1000, 5) and np.abs(train["actions"]).max() <= 1
    objects = np.load(tmp_path / f"{name}.npz")["qpos"][:, ROBOT_QPOS:]
    assert (np.ptp(objects, axis=0) > 0.02).any()


def test_noisy_data_are_the_markov_oracle_with_noise_and_random_actions():
    """cube-single-noisy: the closed-loop oracle with per-episode noise and random
    actions, so its actions jump from step to step far more than play's smoothed plan."""
    play = ogbench_data.generate("cube-single-play-v0", episodes=2, seed=4)["actions"]
    noisy = ogbench_data.generate("cube-single-noisy-v0", episodes=2, seed=4)["actions"]
    jump = lambda a: np.abs(np.diff(a, axis=0)).mean()
    assert jump(noisy) > 3 * jump(play)


def test_play_dataset_loads_with_ogbench_and_the_oracle_moves_the_cube(tmp_path, capsys):
    """cube-single-play by the play recipe: 1,001-step episodes that OGBench's loader
    reads, and in them the plan oracle picks the cube up and puts it elsewhere, task
    after task; `import ogbench` reads them into a library."""
    import ogbench
    name = "cube-single-play-v0"
    ogbench_data.write(tmp_path, name, episodes=1, seed=3)
    env, train, val = ogbench.make_env_and_datasets(name, dataset_path=str(tmp_path / f"{name}.npz"))
    assert train["observations"].shape == (1000, 28) and train["actions"].shape == (1000, 5)
    assert val["observations"].shape == (1000, 28)
    raw = np.load(tmp_path / f"{name}.npz")
    assert raw["terminals"].sum() == 1 and raw["terminals"][-1] == 1
    cube = raw["qpos"][:, env.unwrapped.model.joint("object_joint_0").qposadr[0]:][:, :3]
    assert cube[:, 2].max() > 0.1  # lifted off the table (it rests at z = 0.02)
    moves = np.linalg.norm(np.diff(cube[cube[:, 2] < 0.03][:, :2], axis=0), axis=1)
    assert (moves > 0.05).sum() >= 2  # set down somewhere new, at least twice
    # into one library per phase, each in its phase's dimensions of the task's features
    assert main(["import", "ogbench", str(tmp_path / f"{name}.npz"), "--phases", "hand",
                 "--library", str(tmp_path / "lib.sqlite")]) == 0
    from crowdskill.envs.ogbench_cube import CARRY, NAMES, REACH, features
    from crowdskill.library import KnowledgeLibrary
    X = features(raw["observations"])
    for phase, dims in (("reach", REACH), ("carry", CARRY)):
        lib = KnowledgeLibrary.open(tmp_path / f"lib.{phase}.sqlite")
        assert lib.stats()["demonstrations"] == 1 and lib.space.names == list(dims)
        np.testing.assert_allclose(lib.demonstration(1).states,
                                   X[:, [NAMES.index(n) for n in dims]], atol=1e-6)
        lib.close()
    assert not (tmp_path / "lib.sqlite").exists()
    # and the evaluation runs the two phases on the official task's goal
    js = tmp_path / "cube.json"
    assert main(["eval", "ogbench", "--dataset", name, "--dataset-path",
                 str(tmp_path / f"{name}.npz"), "--tasks", "1", "--episodes-per-task", "1",
                 "--no-baselines", "--phases", "hand", "--out", str(tmp_path),
                 "--json", str(js)]) == 0
    run = json.loads(js.read_text())["runs"][0]
    assert {k: v["dims"] for k, v in run["phases"].items()} == {"reach": list(REACH),
                                                                 "carry": list(CARRY)}
    assert all(v["cells"] > 1 for v in run["phases"].values())
    # with the phases found in the data (the default): the contact, the carry on the
    # cube's position, the reach relative to the cube (four episodes: a residual wants
    # five exits a coefficient)
    ogbench_data.write(tmp_path / "four", name, episodes=4, seed=5)
    assert main(["eval", "ogbench", "--dataset", name, "--dataset-path",
                 str(tmp_path / "four" / f"{name}.npz"), "--tasks", "1",
                 "--episodes-per-task", "1", "--no-baselines", "--out", str(tmp_path),
                 "--json", str(js)]) == 0
    out = json.loads(js.read_text())
    run = out["runs"][0]
    assert out["plan"]["phases"] == "data" and run["phase_finder"]["mode"] == "gripper_contact"
    dims = {k: v["dims"] for k, v in run["phases"].items()}
    assert set(dims) == {"gripper_contact-low", "gripper_contact-high"}
    assert {"cube_x", "cube_y", "cube_z"} <= set(dims["gripper_contact-high"])
    assert any(d.startswith("eff_") and d.endswith("-rel") for d in dims["gripper_contact-low"])
    capsys.readouterr()
    assert main(["import", "ogbench", str(tmp_path / f"{name}.npz"), "--cell-size", "0.1",
                 "--library", str(tmp_path / "other.sqlite")]) == 2
    assert "phases, each with its own cell size" in capsys.readouterr().err


def test_maze_helpers():
    task = OGBenchTask(NAME)
    m = task.maze_map
    d = grid_distances(m, (1, 1))
    assert d[1, 1] == 0 and (d[m == 1] == -1).all() and d.max() > 8
    free = np.argwhere(m == 0)
    hall = [tuple(c) for c in free if is_hallway(m, tuple(c))]
    assert 0 < len(hall) < len(free)


def test_a_maze_without_teleporters_has_no_draws(dataset):
    from crowdskill.jobs.ogbench_eval import build_libraries, demonstrations
    task = OGBenchTask(NAME)
    (lib,) = build_libraries(task, demonstrations(task, dataset))[0].values()
    assert len(lib.graph().drawn) == 0


def test_import_reads_every_episode_through_the_library(dataset, tmp_path):
    lib_path = tmp_path / "lib.sqlite"
    assert main(["import", "ogbench", str(dataset), "--library", str(lib_path)]) == 0
    from crowdskill.library import KnowledgeLibrary
    lib = KnowledgeLibrary.open(lib_path)
    s = lib.stats()
    assert s["demonstrations"] == 1000 and s["cells"] > 100
    d = lib.demonstration(1)
    assert (d.mentor, d.source, d.outcome, d.task) == ("oracle", "dataset", "unknown", NAME)
    np.testing.assert_allclose(d.states, np.load(dataset)["observations"][:201], atol=1e-6)


def test_add_many_rejects_a_malformed_demonstration_and_changes_nothing(dataset):
    from crowdskill.jobs.ogbench_eval import build_library, demonstrations
    task = OGBenchTask(NAME)
    lib, _ = build_library(task.space, task.controls, demonstrations(task, dataset))
    demos = ogbench_data.demonstrations(
        {k: v[:2010] for k, v in np.load(dataset).items()}, NAME, 0.1, task.observe)
    bad = demos[3]
    bad.controls[5, 0] = np.nan
    before = lib.stats()
    with pytest.raises(DemonstrationError, match=r"controls.*demonstration 3"):
        lib.add_many(demos)
    assert lib.stats() == before


def test_eval_quick_solves_the_official_tasks(dataset, tmp_path, monkeypatch):
    from crowdskill.gp import GPHyperparameters
    fits, fit = [], GPHyperparameters.fit  # the one place hyperparameters are fitted
    monkeypatch.setattr(GPHyperparameters, "fit",
                        staticmethod(lambda *a, **k: fits.append(1) or fit(*a, **k)))
    js = tmp_path / "r.json"
    assert main(["eval", "ogbench", "--dataset", NAME, "--dataset-path", str(dataset),
                 "--tasks", "3", "5", "--episodes-per-task", "3", "--no-baselines",
                 "--out", str(tmp_path), "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    for k in ("provenance", "dataset", "transitions", "cells", "build_s", "tasks",
              "success_rate", "control_hz", "published", "baselines"):
        assert k in r
    ok = sum(t["successes"] for t in r["tasks"])
    assert r["transitions"] == 201_000 and r["success_rate"] == ok / 6
    assert ok >= 5  # of 6
    # a new goal without refitting: the GP's hyperparameters are fitted once, for the
    # one library, however many goals its episodes set
    assert len(fits) == 1 and r["runs"][0]["goal_seconds_p50"] is not None
    assert (tmp_path / f"{NAME}.png").exists()


def test_the_baselines_act_on_the_same_data(dataset):
    from crowdskill.evaluation import run_episode
    from crowdskill.jobs.ogbench_eval import build_libraries, demonstrations, make_policy
    task = OGBenchTask(NAME)
    demos = demonstrations(task, dataset)
    libs, _ = build_libraries(task, demos, factor=2.0)
    env = task.make_env()
    graph = make_policy("graph_search", task, libs, demos,
                        {"cell_size_factor": 2.0, "gain": 2.5})
    gcbc = make_policy("gcbc", task, libs, demos, {"hidden": [32], "alpha": 1e-4,
                                                   "max_iter": 3, "samples": 5000})
    e = run_episode(task, env, graph, 3, 1)
    assert e.modes["route"] > 0 and e.success  # task 3 is a short one
    # GCBC is goal-conditioned: the same state gets other controls for other goals
    x = demos[0].states[0]
    us = []
    for g in ([x[0] + 8.0, x[1]], [x[0], x[1] + 8.0]):
        gcbc.set_goal(task.goal_region(g))
        us.append(gcbc(x))
    assert not np.allclose(us[0], us[1], atol=1e-3)


@pytest.mark.parametrize("name", [NAME, "pointmaze-giant-stitch-v0"])
def test_our_oracle_is_the_environments(name):
    from crowdskill.envs.ogbench import Oracle, make_env, spec
    env = make_env(spec(name).env_id)
    env.reset(seed=0)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    lo = np.array(u.ij_to_xy((0, 0))) - 2.0
    hi = np.array(u.ij_to_xy(np.array(u.maze_map.shape) - 1)) + 2.0
    ours = Oracle(env)
    for _ in range(300):
        xy, goal = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if u.maze_map[u.xy_to_ij(goal)] != 0:
            continue
        np.testing.assert_array_equal(ours.subgoal(xy, goal),
                                      np.asarray(u.get_oracle_subgoal(xy, goal)[0], float))


TELEPORT = "pointmaze-teleport-stitch-v0"


def test_a_teleporters_draw_is_the_episodes_own():
    """A step onto an inbound pad sends the point to an outbound pad drawn from the
    episode's seed: the same seed the same pad, other seeds the others."""
    task = OGBenchTask(TELEPORT)
    env = task.make_env()
    u = env.unwrapped

    def landing(seed):
        task.reset(env, {"init_ij": (4, 6), "goal_ij": (7, 10)}, seed=seed)
        task.step(env, np.zeros(2))
        return u.xy_to_ij(task.step(env, np.zeros(2))[0])
    first = [landing(s) for s in range(12)]
    assert first == [landing(s) for s in range(12)]
    assert set(first) == {(1, 7), (6, 1), (6, 10)}


@pytest.fixture(scope="module")
def teleport_library(tmp_path_factory):
    from crowdskill.jobs.ogbench_eval import build_libraries, demonstrations
    out = tmp_path_factory.mktemp("tp")
    ogbench_data.write(out, TELEPORT, episodes=1500, seed=7)
    task = OGBenchTask(TELEPORT)
    raw = np.load(out / f"{TELEPORT}.npz")
    libs, _ = build_libraries(task, demonstrations(task, out / f"{TELEPORT}.npz"), factor=2.0)
    (lib,) = libs.values()
    return task, raw, lib


def test_teleport_data_follow_the_recipe(teleport_library):
    task, raw, _ = teleport_library
    u = task.make_env().unwrapped
    X = raw["observations"][:, :2]
    eps = ogbench_data.episodes_of(raw)
    # a start walled in has itself for goal (no cell is 4 steps away): it stays there
    shut = [(a, b) for a, b in eps if u.xy_to_ij(X[a]) == (1, 7)]
    assert shut and all(u.xy_to_ij(X[b - 1]) == (1, 7) for a, b in shut)
    # the oracle knows the walls only: some episodes walk onto a pad and jump
    steps = np.linalg.norm(np.diff(X, axis=0), axis=1)[raw["terminals"][:-1] < 0.5]
    assert (steps > 2.0).sum() > 100 and np.percentile(steps, 99) < 0.3


def test_a_route_past_the_teleporters_prices_their_risk(teleport_library):
    """From beside a pad to (7, 1): through the pad is a few steps when the draw lands
    in (6, 1), and a third of the draws wall the point in for good. The data show both;
    the priced route takes the long way round, the unpriced one the pad."""
    from crowdskill.synthesis.recovery import Reachability
    task, _, lib = teleport_library
    u = task.make_env().unwrapped
    goal = task.goal_region(np.array(u.ij_to_xy((7, 1))))
    targets = lib.target_cells(goal)
    start = np.array(u.ij_to_xy((5, 6)))
    g = lib.graph()
    assert len(g.drawn) > 10
    cell = lib.locate(start)[0]
    w = Reachability(lib, targets).weights()
    priced = lib.route_from_cell(cell, goal, targets=targets, weights=w)
    plain = lib.route_from_cell(cell, goal, targets=targets)
    visited = lambda r: {u.xy_to_ij(x) for x in r.states}
    assert (4, 6) not in visited(priced) and (3, 6) in visited(priced)
    assert priced.cost > 4 * plain.cost
    assert not any(np.isfinite(w[g.drawn]))   # every pad's draws reach the walled cell
    # an outbound pad for goal: a jump lands there, but the pads it left are no way in
    pad = task.goal_region(np.array(u.ij_to_xy((6, 10))))
    hit = {u.xy_to_ij(x) for x in lib.cell_states[lib.target_cells(pad)]}
    assert (6, 10) in hit and not hit & {(4, 6), (5, 1)}


def test_cube_task_goal_is_the_cube_position_whatever_the_arm_does():
    """The cube task's goal region bounds the cube's position only, and agrees with the
    environment's own success."""
    from crowdskill.envs.ogbench_cube import CubeTask
    task = CubeTask("cube-single-play-v0", phases="hand")
    env = task.make_env()
    here = {"init_xyzs": [[0.40, 0.10, 0.02]], "goal_xyzs": [[0.40, 0.10, 0.02]]}
    s = task.reset(env, here, seed=1)
    assert s.shape == (10,) and task.goal.contains(s[None])[0]
    moved = s.copy()
    moved[:7] = task.space.low[:7]  # the arm elsewhere, the gripper shut: still the goal
    assert task.goal.contains(moved[None])[0]
    carry = task.phases["carry"].space  # and on the carry's space, which holds the cube
    assert task.goal.on(carry).contains(task.phases.cut("carry", moved)[None])[0]
    s, _, _, _, info = task.step(env, np.zeros(5))
    assert info["success"] and task.goal.contains(s[None])[0]
    # either side of the 0.04 m tolerance (the start is jittered by up to 0.014 m)
    for dy, inside in ((0.02, True), (0.06, False), (0.20, False)):
        goal = {"init_xyzs": [[0.40, 0.10, 0.02]], "goal_xyzs": [[0.40, 0.10 - dy, 0.02]]}
        s = task.reset(env, goal, seed=1)
        s, _, _, _, info = task.step(env, np.zeros(5))
        assert bool(info["success"]) == inside == bool(task.goal.contains(s[None])[0]), dy
    np.testing.assert_allclose(task.reset(env, 1, seed=4), task.reset(env, 1, seed=4))
    env.close()


def test_puzzle_task_reads_the_buttons_and_its_goal_agrees_with_success():
    """The puzzle's state holds each button's state as the environment has it; the goal
    region bounds the buttons only and agrees with the environment's own success; and
    every change of the buttons in data by the recipe is our press rule (the tuning
    tasks' goals are drawn with it)."""
    from crowdskill.envs.ogbench import task_for
    from crowdskill.envs.ogbench_puzzle import press
    task = task_for("puzzle-3x3-play-v0")
    env = task.make_env()
    init = [1, 0, 0, 1, 1, 0, 0, 0, 1]
    for goal, solved in ((init, True), (press(init, 4, 3, 3).tolist(), False)):
        s = task.reset(env, {"init_button_states": init, "goal_button_states": goal}, seed=2)
        assert s.shape == (6 + 9,) and s[6:].tolist() == init
        s, _, _, _, info = task.step(env, np.zeros(5))
        assert s[6:].tolist() == list(info["button_states"]) == init
        assert bool(info["success"]) == solved == bool(task.goal.contains(s[None])[0])
        elsewhere = s.copy()
        elsewhere[:6] = task.space.low[:6]   # the arm elsewhere: the same goal or not
        assert bool(task.goal.contains(elsewhere[None])[0]) == solved
    env.close()
    data = ogbench_data.generate("puzzle-3x3-play-v0", episodes=1, seed=3)
    B = task.observe(data["observations"])[:, 6:].astype(int)
    changed = np.flatnonzero((B[1:] != B[:-1]).any(1))
    assert len(changed) >= 5
    for t in changed:
        assert any(np.array_equal(press(B[t], i, 3, 3), B[t + 1]) for i in range(9)), t


def test_cube_reach_is_in_the_cubes_frame_and_the_carry_lasts_while_held():
    """The reach's state does not depend on where the cube lies, nor on a quarter turn
    of it; the phase is carry once the held cube is off the table, and stays so while
    it is held, down to the table."""
    from crowdskill.envs.ogbench_cube import NAMES, CubeTask, features
    task = CubeTask("cube-single-play-v0", phases="hand")
    O = np.zeros(28)
    O[19:22] = (0.5, -1.0, 0.2)                   # the cube at rest (observation units)
    O[12:15] = O[19:22] + (0.03, 0.0, 0.4)        # the effector 3 mm aside, 4 cm above
    O[15:17] = np.cos(0.3), np.sin(0.3)
    O[26:28] = np.cos(0.1), np.sin(0.1)
    moved = O.copy()
    moved[[12, 13, 19, 20]] += (1.5, 2.0, 1.5, 2.0)  # arm and cube 15 cm and 20 cm away
    turned = O.copy()
    turned[26:28] = np.cos(0.1 + np.pi / 2), np.sin(0.1 + np.pi / 2)
    X = features(np.array([O, moved, turned]))
    reach, carry = task.phases.cut("reach", X), task.phases.cut("carry", X)
    np.testing.assert_allclose(reach[1], reach[0], atol=1e-12)
    np.testing.assert_allclose(reach[2], reach[0], atol=1e-12)
    assert not np.allclose(carry[1], carry[0])
    assert X[0, NAMES.index("rel_x")] == pytest.approx(np.arcsinh(0.3))  # 3 mm / 1 cm
    # the phases along a pick and place
    state = X[0].copy()
    c, z = NAMES.index("gripper_contact"), NAMES.index("cube_z")
    previous = None
    seen = []
    for contact, height in ((0.0, 0.2), (1.0, 0.2), (1.0, 0.5), (1.0, 0.3), (1.0, 0.2),
                            (0.0, 0.2), (1.0, 0.3)):
        state[c], state[z] = contact, height
        previous = task.phases.select(state, previous)
        seen.append(previous)
    assert seen == ["reach", "reach", "carry", "carry", "carry", "reach", "reach"]


def test_gcbc_conditions_on_the_goal_dimensions_only():
    """GCBC's goal features are the dimensions the goal is given in (the cube's
    position), so an arm pose nobody asked for does not enter its input."""
    from crowdskill.baselines import GoalConditionedBC
    from crowdskill.demonstrations import Demonstration
    from crowdskill.space import StateSpace
    space = StateSpace(["arm", "cube"], [0.0, 0.0], [1.0, 1.0])
    controls = StateSpace(["u"], [-1.0], [1.0])
    rng = np.random.default_rng(0)
    demos = [Demonstration(np.arange(20) * 0.1, rng.random((20, 2)), rng.uniform(-1, 1, (20, 1)))
             for _ in range(5)]
    kw = dict(hidden=(8,), max_iter=5, samples=200)
    full = GoalConditionedBC(space, controls, **kw).fit(demos)
    cube = GoalConditionedBC(space, controls, goal_dims=["cube"], **kw).fit(demos)
    assert full.model_.n_features_in_ == 4 and cube.model_.n_features_in_ == 3
    goal = Region(space, {"cube": (0.4, 0.6)})
    cube.set_goal(goal)
    # a region's goal is where the episodes were inside it (hindsight goals were reached
    # states), the box centre where none was
    S = np.vstack([d.states for d in demos])
    np.testing.assert_allclose(cube._g, [[S[goal.contains(S)][:, 1].mean()]])
    cube.set_goal(Region(space, {"cube": (2.0, 3.0)}))
    np.testing.assert_allclose(cube._g, [[2.5]])
    assert cube([0.2, 0.3]).shape == (1,)
    with pytest.raises(ValueError, match=r"\['cub'\] are not state dimensions"):
        GoalConditionedBC(space, controls, goal_dims=["cub"], **kw).fit(demos)


def test_tuning_ties_keep_the_default_knobs_then_take_the_coarser_cells():
    from crowdskill.jobs.ogbench_eval import DEFAULTS
    from crowdskill.jobs.ogbench_tune import _prefer, candidates
    cands = candidates()["crowdskill"]
    key = _prefer(DEFAULTS["crowdskill"])
    by_cells = [c for c in cands if key(c)[0]]
    knobs = [c for c in cands if not key(c)[0]]
    assert {c["cell_size_factor"] for c in by_cells} == {0.25, 0.5, 1.0, 2.0} and knobs
    # every method the same budget of candidates
    assert len({len(v) for v in candidates().values()}) == 1
    # a knob change never wins a tie against the default knobs, even at a finer cell size
    finest = min(by_cells, key=lambda c: c["cell_size_factor"])
    assert all(key(finest) > key(k) for k in knobs)
    # among the default knobs, the coarser cells
    assert max(by_cells, key=key)["cell_size_factor"] == 2.0


def test_every_recorded_ogbench_evaluation_ran_its_tuning_choice_on_test_datasets():
    """Each OGBench result file ran the parameters the tuning file chose for its
    dataset, on test-seed datasets, every method on the same tasks; the tuning chose on
    a tuning-seed dataset with the same budget for every method."""
    from pathlib import Path
    results = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    tunings = sorted(results.glob("ogbench-tuning*.json"))
    evals = sorted(p for p in results.glob("ogbench-*.json") if p not in tunings
                   and "agent" not in json.loads(p.read_text()))  # untuned: its own test
    if not tunings or not evals:
        pytest.skip("no OGBench tuning or evaluation recorded")
    tuned = {p.name: json.loads(p.read_text()) for p in tunings}
    for path in evals:
        ev = json.loads(path.read_text())
        name = ev["dataset"]
        argv = ev["provenance"]["argv"]
        t = tuned[Path(argv[argv.index("--params") + 1]).name]   # the file it ran with
        assert ev["params"] == t["chosen"][name], path.name
        # tuned with the phases it ran (a file from before the option: hand-written)
        if "pointmaze" not in name:
            assert (t["record"][name].get("phases", "hand")
                    == ev["plan"].get("phases", "hand")), path.name
        assert all(s >= 10_000 for s in ev["plan"]["dataset_seeds"]), path.name
        rec = t["record"][name]
        assert all(s < 10_000 for s in rec["split"]["crowds"]), name
        budget = {m: v["episodes"] for m, v in rec.items() if isinstance(v, dict)
                  and "episodes" in v}
        assert len(set(budget.values())) == 1, (name, budget)
        for run in ev["runs"]:
            tasks = {m: [x["task_id"] for x in v["tasks"]] for m, v in run["methods"].items()}
            assert all(v == ev["plan"]["tasks"] for v in tasks.values()), path.name


def test_a_dataset_with_data_but_no_evaluation_task_says_so():
    from crowdskill.envs.ogbench import task_for
    from crowdskill.tasks import UnknownName
    with pytest.raises(UnknownName, match="no evaluation task"):
        task_for("scene-play-v0")
    assert task_for("cube-single-noisy-v0").goal_dims == ("cube_x", "cube_y", "cube_z")


def test_a_test_datasets_first_evaluation_is_the_held_out_one(tmp_path, monkeypatch, capsys):
    """Each run says whether its dataset seed was on its first evaluation (the ledger's
    count before it); a user's own file has no seed of ours, so no such flag."""
    monkeypatch.setenv("CROWDSKILL_LEDGER", str(tmp_path / "ledger.jsonl"))
    args = ["eval", "ogbench", "--dataset", NAME, "--dataset-seeds", "10000",
            "--episodes", "40", "--data", str(tmp_path / "data"), "--tasks", "1",
            "--episodes-per-task", "1", "--out", str(tmp_path)]
    seen = []
    for k in range(2):
        js = tmp_path / f"r{k}.json"
        assert main(args + ["--no-baselines", "--json", str(js)]) == 0
        r = json.loads(js.read_text())
        seen.append((r["held_out"], r["runs"][0]["held_out"], r["runs"][0]["ledger_seen"]))
    assert seen == [(True, True, 0), (False, False, 1)]
    npz = tmp_path / "data" / "seed10000-40" / f"{NAME}.npz"
    js = tmp_path / "own.json"
    assert main(["eval", "ogbench", "--dataset", NAME, "--dataset-path", str(npz), "--tasks",
                 "1", "--episodes-per-task", "1", "--out", str(tmp_path), "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert r["held_out"] is None and r["runs"][0]["ledger_seen"] is None
    assert r["baseline_budgets"]["gcbc"]["steps_at_most"] > 0
    # a seed twice in one run would be flagged held out twice: refused before any work
    capsys.readouterr()
    assert main(args[:5] + ["10001", "10001"] + args[6:]) == 2
    assert "a seed twice" in capsys.readouterr().err


def test_params_for_refuses_a_choice_tuned_with_other_phases(tmp_path, capsys):
    """A cube's cell sizes tuned on the hand-written phases' state are not the data
    phases' (another state): `eval` and `import` refuse them, and say how to get the
    right ones; a maze has one phase, so any choice is its own."""
    from crowdskill.jobs.ogbench_eval import params_for
    cube, maze = "cube-single-play-v0", NAME
    js = tmp_path / "t.json"
    choice = {"crowdskill": {"cell_size_factor": 0.25}}
    js.write_text(json.dumps({"chosen": {cube: choice, maze: choice},
                              "record": {cube: {"phases": "hand"}, maze: {}}}))
    assert params_for(cube, js, "hand") == choice
    with pytest.raises(SystemExit, match="tuned with --phases hand, not data"):
        params_for(cube, js, "data")
    assert params_for(maze, js, "data") == params_for(maze, js, "hand") == choice
    # and the commands ask with the phases they run: refused before any data are read
    capsys.readouterr()
    assert main(["eval", "ogbench", "--dataset", cube, "--params", str(js),
                 "--data", str(tmp_path / "none")]) == 2
    assert main(["import", "ogbench", str(tmp_path / f"{cube}.npz"), "--params", str(js)]) == 2
    err = capsys.readouterr().err
    assert err.count("tuned with --phases hand, not data") == 2, err
    assert not (tmp_path / "none").exists()
    # a record from before the option: the hand-written phases were the only ones
    js.write_text(json.dumps({"chosen": {cube: choice}, "record": {cube: {}}}))
    with pytest.raises(SystemExit, match="--phases hand"):
        params_for(cube, js, "data")
    assert params_for(cube, js, "hand") == choice
