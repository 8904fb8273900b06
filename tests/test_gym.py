"""`crowdskill eval gym` on the evaluation harness: a user's task through --task, an
environment without dt, no parameters looked up by env id, ties and a goal without cells
said out loud, the out-of-range message, tuning refusing test seeds."""
import doctest
import json
import textwrap

import gymnasium as gym
import numpy as np
import pytest

from crowdskill.cli import main
from crowdskill.demonstrations import Demonstration, DemonstrationError
from crowdskill.envs import gym_tasks
from crowdskill.envs.gym_tasks import GymTask
from crowdskill.evaluation import TestSeedError
from crowdskill.goals import Region
from crowdskill.space import StateSpace

# A user's task module: a point mass on a line (an environment of the user's own, with no
# dt and no render_fps), to be brought to rest at x = 1 by a crowd of PD mentors.
USER_TASK = textwrap.dedent('''
    import gymnasium as gym
    import numpy as np
    from crowdskill.envs.gym_tasks import GymTask, TaskDescription
    from crowdskill.goals import Region
    from crowdskill.mentors.gym_crowds import Mentor, scripted_crowd
    from crowdskill.space import StateSpace

    class PointMass(gym.Env):
        metadata = {}
        def __init__(self):
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
            self.observation_space = gym.spaces.Box(-3.0, 3.0, (2,), np.float64)
        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.state = np.array([0.0, 0.0])
            return self.state.copy(), {}
        def step(self, a):
            x, v = self.state
            v = v + 0.1 * float(a[0])
            x = x + 0.1 * v
            self.state = np.array([x, v])
            done = abs(x - 1.0) < 0.05 and abs(v) < 0.1
            return self.state.copy(), -abs(x - 1.0), bool(done), False, {}

    def set_state(env, s):
        env.unwrapped.state = np.array(s, np.float64)

    def _task(target):
        space = StateSpace(["x", "v"], [-0.5, -1.0], [1.5, 1.0])
        controls = StateSpace(["a"], [-1.0], [1.0])
        goal = Region(space, {"x": (0.95, 1.05), "v": (-0.1, 0.1)})
        t = GymTask(PointMass, space, controls, goal, max_steps=60, set_state=set_state)

        def crowd(seed):
            rng = np.random.default_rng(seed)
            ms = [Mentor(f"m{i}", lambda s, k=rng.uniform(2, 4): np.array(
                      [k * (target - s[0]) - 2.5 * s[1]]), noise=0.05, rng=rng)
                  for i in range(5)]
            return scripted_crowd(t, ms, lambda r: np.array([r.uniform(0.0, 0.3), 0.0]), rng,
                                  per_mentor=2)
        return TaskDescription(t, crowd=crowd, name="point-mass",
                               starts=lambda r: np.array([r.uniform(0.0, 0.4), 0.0]))

    def task():
        return _task(1.0)

    def hopeless():       # mentors who stop at x = 0.5: no demonstration reaches the goal
        return _task(0.5)
''')


@pytest.fixture
def user_module(tmp_path):
    p = tmp_path / "user_task.py"
    p.write_text(USER_TASK)
    return p


def _run(argv):
    return main(["eval", "gym", *map(str, argv)])


def test_user_task_via_task_flag_writes_json_with_provenance_and_modes(user_module, tmp_path,
                                                                       capsys):
    js = tmp_path / "out.json"
    assert _run(["--task", f"{user_module}:task", "--starts", 3, "--tuning-starts", 2,
                 "--candidates", 2, "--no-sweep", "--methods", "crowdskill", "bc", "knn",
                 "replay", "sobol", "--json", js]) == 0
    r = json.loads(js.read_text())
    for k in ("env", "crowd", "starts", "demos", "demo_failures", "cells", "cell_size",
              "validation", "methods", "provenance"):
        assert k in r, k
    p = r["provenance"]
    assert len(p["commit"]) == 40 and p["seeds"]["evaluation_crowd"] == 10_000
    assert p["seeds"]["evaluation_crowd_role"] == "test"
    assert p["seeds"]["tuning"]["crowds"] == [100]
    assert r["env"] == "PointMass" and r["starts"] == 3 and r["demos"] == 10
    # the cell size is the chosen factor of this crowd's data scale
    assert r["cell_size"] == pytest.approx(r["cell_size_factor"] * r["data_scale"])
    assert set(r["methods"]) == {"crowdskill", "bc", "knn", "replay", "sobol"}
    for name, m in r["methods"].items():
        assert {"successes", "mean_return", "control_hz", "modes", "fallback_reasons"} <= set(m)
        assert sum(m["modes"].values()) > 0
    assert set(r["methods"]["bc"]["modes"]) == {"direct"}
    assert set(r["methods"]["crowdskill"]["modes"]) <= {"route", "borrowed", "hold",
                                                          "approach", "fallback"}
    assert r["methods"]["crowdskill"]["successes"] >= 2  # the skill is in every demonstration
    # the same validation budget for every tuned method
    eps = r["validation"]["episodes"]
    assert set(eps) == {"crowdskill", "bc", "knn", "sobol"} and len(set(eps.values())) == 1
    assert "crowdskill - best baseline" in capsys.readouterr().out


def test_a_goal_no_demonstration_reaches_and_a_tie_are_said(user_module, tmp_path, capsys):
    js = tmp_path / "hopeless.json"
    _run(["--task", f"{user_module}:hopeless", "--starts", 2, "--tuning-starts", 2,
          "--candidates", 2, "--no-sweep", "--methods", "crowdskill", "knn", "--json", js])
    r = json.loads(js.read_text())
    out = capsys.readouterr().out
    assert any("no demonstration reaches the goal region; nearest archived state is" in w
               for w in r["warnings"])
    assert "WARNING" in out and "no demonstration reaches the goal region" in out
    # every candidate 0/2: the tie is reported, and the first listed (the default) taken
    ties = r["validation"]["ties"]
    assert "crowdskill" in ties and "knn" in ties
    assert r["params"]["knn"] == ties["knn"][0] == {"k": 5, "scale": "standard"}
    assert "TIE in knn" in out and "tie among 2" in out
    assert r["methods"]["crowdskill"]["fallback_reasons"].get("goal has no cell", 0) > 0


def test_tuning_refuses_a_test_seed(user_module, tmp_path):
    with pytest.raises(TestSeedError):
        _run(["--task", f"{user_module}:task", "--tuning-seeds", 10_001, "--starts", 2])
    with pytest.raises(TestSeedError):
        _run(["--env", "Pendulum-v1", "--tuning-seeds", 100, 19_999, "--quick"])


def test_dt_without_an_env_dt_and_the_docstring_example():
    space = StateSpace(["x", "v"], [0, -1], [1, 1])
    controls = StateSpace(["a"], [-1], [1])
    goal = Region(space, {"x": (0.9, 1.0)})

    class NoDt(gym.Env):
        metadata = {"render_fps": 20}
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)

        def reset(self, seed=None, options=None):
            return np.zeros(2), {}

        def step(self, a):
            return np.zeros(2), 0.0, False, False, {}

    class Bare(NoDt):
        metadata = {}

    t = GymTask(NoDt, space, controls, goal, max_steps=5)
    assert t.dt(t.make_env()) == pytest.approx(0.05) and t.max_steps == 5
    assert GymTask(Bare, space, controls, goal, max_steps=5).dt() == 1.0
    assert GymTask(Bare, space, controls, goal, max_steps=5, control_period=0.2).dt() == 0.2
    # a start without set_state is a reset seed; a state needs set_state
    assert np.allclose(t.reset(t.make_env(), 3), 0.0)
    with pytest.raises(ValueError, match="set_state"):
        t.reset(t.make_env(), np.array([0.5, 0.0]))
    res = doctest.testmod(gym_tasks)
    assert res.attempted >= 8 and res.failed == 0


def test_no_parameter_is_looked_up_by_env_id():
    from crowdskill.jobs import gym_methods
    src = open(gym_methods.__file__).read() + open(gym_tasks.__file__).read()
    from crowdskill.jobs import gym_eval
    src += open(gym_eval.__file__).read()
    assert "LIBRARY[" not in src and "env_id]" not in src
    from crowdskill.mentors.gym_crowds import builtin
    with pytest.raises(ValueError, match="--task module:function"):
        builtin("Acrobot-v1", "noisy")


def test_out_of_range_message_quotes_the_enforced_range():
    space = StateSpace(["x"], [0.0], [2.0], tolerance=0.05)
    controls = StateSpace(["u"], [-1.0], [1.0])
    ok = Demonstration([0, 1, 2], [[0.0], [2.09], [1.0]], [[0], [0], [0]])
    ok.validated(space, controls)  # within the tolerance: accepted
    bad = Demonstration([0, 1, 2], [[0.0], [2.2], [1.0]], [[0], [0], [0]])
    with pytest.raises(DemonstrationError) as e:
        bad.validated(space, controls)
    assert e.value.row == 1 and "[-0.1, 2.1]" in str(e.value) and "x = 2.2" in str(e.value)


def test_inverted_pendulum_partial_crowd_follows_its_rule():
    """docs/gym-protocol.md: 4 quitters who hold the balance 1-6 s then let go, 6
    one-sided mentors; every demonstration fails."""
    from crowdskill.mentors.gym_crowds import crowd_demonstrations, inverted_pendulum_oracle
    task = gym_tasks.inverted_pendulum_task()
    demos = crowd_demonstrations(task, "partial", seed=100)
    assert len(demos) == 50 and all(d.outcome == "failure" for d in demos)
    quit_ = [d for d in demos if d.mentor.startswith("quitter")]
    assert len(quit_) == 20 and min(len(d) for d in quit_) >= 26
    assert max(len(d) for d in demos if not d.mentor.startswith("quitter")) < 200
    right = np.concatenate([inverted_pendulum_oracle(d, 5) for d in demos if len(d) > 1])
    assert 0.2 < right.mean() < 0.8


def test_the_example_tasks_load_as_a_user_would():
    from pathlib import Path

    from crowdskill.envs.gym_tasks import TaskDescription
    from crowdskill.jobs.gym_eval import load_task
    root = Path(__file__).resolve().parents[1] / "examples"
    car = load_task(f"{root / 'mountain_car.py'}:task")
    assert isinstance(car, TaskDescription) and car.task.name == "MountainCarContinuous-v0"
    env = car.task.make_env()
    assert not hasattr(env.unwrapped, "dt") and car.task.dt(env) == pytest.approx(1 / 30)
    s = car.task.reset(env, car.starts(np.random.default_rng(0)), seed=0)
    assert s.shape == (2,)
    ip2 = load_task(f"{root / 'double_pendulum.py'}:task")
    assert ip2.task.space.dim == 6 and ip2.task.max_steps == 1000
    with pytest.raises(SystemExit, match="MODULE:FUNCTION"):
        load_task("no_colon_here")
