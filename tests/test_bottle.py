import gymnasium as gym
import numpy as np
import pytest

import crowdskill.envs  # noqa: F401  (registers BottlePuzzle-v0)
from crowdskill.envs.bottle import NECK_TOP, BottlePuzzleEnv, state_space
from crowdskill.mentors.bottle import BottleExpert


def test_registered_with_gymnasium_api():
    env = gym.make("BottlePuzzle-v0")
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (12,) and env.action_space.shape == (6,)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert obs.shape == (12,) and isinstance(term, bool) and isinstance(trunc, bool)


def test_ball_rests_stably():
    env = BottlePuzzleEnv()
    env.reset()
    for _ in range(50):  # settle 1 s against the wall
        env.step(np.zeros(6))
    s0 = env.get_state()
    for _ in range(250):  # then 5 s
        env.step(np.zeros(6))
    s = env.get_state()
    assert np.linalg.norm(s[6:9] - s0[6:9]) < 2e-4
    assert np.linalg.norm(s[9:12]) < 1e-3
    assert state_space().out_of_range(s[None]).sum() == 0


@pytest.mark.parametrize("speed", [1.0, 2.5, 5.0])
def test_ball_never_passes_through_the_wall(speed):
    # a tool at its 5 N force limit and 3 N s/m damping moves at most ~1.7 m/s
    env = BottlePuzzleEnv()
    for k in range(12):
        a = 2 * np.pi * k / 12
        s = np.zeros(12)
        s[2] = 0.35
        s[6:9] = [0.0, 0.0, 0.06]
        s[9:12] = [speed * np.cos(a), speed * np.sin(a), 0.3 * speed * (k % 3 - 1)]
        env.reset(options={"state": s})
        for _ in range(50):
            env.step(np.zeros(6))
            b = env.get_state()[6:9]
            assert np.hypot(b[0], b[1]) < 0.062 or b[2] > 0.20, (speed, k, b)
            assert b[2] > 0.0


def test_scripted_expert_solves_it_without_noise():
    env = BottlePuzzleEnv()
    env.reset()
    ex = BottleExpert()
    for _ in range(env.max_steps):
        _, _, term, trunc, _ = env.step(ex(env.get_state(), env.dt))
        if term or trunc:
            break
    assert term, ex.phase
    s = env.get_state()
    assert s[8] > 0.25 and env.ball_on_tool()


def test_state_round_trip():
    env = BottlePuzzleEnv()
    s = np.zeros(12)
    s[:6] = [0.01, -0.02, 0.2, 0.1, -0.1, 1.0]
    s[6:12] = [0.02, 0.01, 0.03, 0.1, 0.0, -0.1]
    env.reset(options={"state": s})
    np.testing.assert_allclose(env.get_state(), s, atol=1e-9)


def test_renders_a_frame():
    env = BottlePuzzleEnv(render_mode="rgb_array", width=160, height=160)
    env.reset()
    try:
        img = env.render()
    except Exception as e:  # no offscreen GL on this machine
        pytest.skip(f"offscreen rendering unavailable: {e}")
    assert img.shape == (160, 160, 3) and img.std() > 5


def test_tool_frame_round_trip_and_symmetry():
    from crowdskill.envs.bottle import control_to_tool, control_to_world, from_tool_frame, to_tool_frame
    rng = np.random.default_rng(0)
    s = rng.normal(0, 0.02, 12)
    s[5] = 2.5
    np.testing.assert_allclose(from_tool_frame(to_tool_frame(s)), s, atol=1e-12)
    u = rng.normal(size=6)
    np.testing.assert_allclose(control_to_world(control_to_tool(u, 1.1), 1.1), u, atol=1e-12)
    # the same scene turned about the bottle's axis looks the same from the tool
    a = 0.7
    t = s.copy()
    for i in (0, 3, 6, 9):
        c, sn = np.cos(a), np.sin(a)
        t[i:i + 2] = [c * s[i] - sn * s[i + 1], sn * s[i] + c * s[i + 1]]
    t[5] = s[5] + a
    np.testing.assert_allclose(np.delete(to_tool_frame(t), 5), np.delete(to_tool_frame(s), 5), atol=1e-12)
    # observations in the tool frame: the ball straight ahead of a tool turned by 1 rad
    env = BottlePuzzleEnv(frame="tool")
    env.reset(options={"state": np.r_[0, 0, 0.3, 0, 0, 1.0,
                                      0.045 * np.cos(1.0), 0.045 * np.sin(1.0), 0.026, 0, 0, 0]})
    obs, *_ = env.step(np.zeros(6))
    assert abs(obs[5] - 1.0) < 0.05 and obs[6] > 0.044 and abs(obs[7]) < 1e-3


@pytest.fixture(scope="module")
def crowd_library():
    from crowdskill.jobs.bottle_eval import CELL_SIZE, FRAME, SEGMENT_POINTS
    from crowdskill.library import KnowledgeLibrary
    from crowdskill.mentors.bottle import crowd_demonstrations
    env = BottlePuzzleEnv(frame=FRAME)
    demos = crowd_demonstrations(env, 50, seed=0)
    lib = KnowledgeLibrary(env.space, env.controls, cell_size=CELL_SIZE,
                           segment_points=SEGMENT_POINTS)
    for d in demos:
        lib.add(d)
    return env, demos, lib


def test_the_crowd_mostly_fails_and_never_starts_beneath(crowd_library):
    from crowdskill.mentors.bottle import beneath_start
    from crowdskill.jobs.bottle_eval import starts_far_from_successes
    env, demos, lib = crowd_library
    assert sum(d.outcome == "failure" for d in demos) >= 40
    assert len({d.mentor for d in demos}) == 10
    for d in demos:  # every demonstration starts with the tool above the neck
        assert d.states[0, 2] > NECK_TOP
        # ... and the mentors who lag steer gently instead of swinging between the limits
        assert np.abs(d.controls[:, :3]).mean() < 0.1 * env.controls.high[0]
    rng = np.random.default_rng(1000)
    starts = [env.to_frame(beneath_start(rng)) for _ in range(20)]
    assert starts_far_from_successes(lib, demos, starts).min() > 1.0
    assert lib.n_cells < 8000


def test_the_controller_solves_some_ball_beneath_starts(crowd_library):
    from crowdskill.envs.bottle import goal_region
    from crowdskill.jobs.bottle_eval import FRAME, episode, make_controller
    from crowdskill.mentors.bottle import beneath_start
    env, _, lib = crowd_library
    ctrl = make_controller(lib, goal_region(FRAME))
    rng = np.random.default_rng(1000)
    starts = [beneath_start(rng) for _ in range(10)]
    solved = [episode(env, ctrl, s, ctrl.reset)["success"] for s in starts[:6]]
    assert sum(solved) >= 2  # the 82 % of the 50-start evaluation, loosely


def test_eval_writes_the_report_and_the_json_other_tools_read(tmp_path):
    import json

    from crowdskill.cli import main
    out, js = tmp_path / "out", tmp_path / "eval.json"
    assert main(["eval", "bottle", "--starts", "1", "--rounds", "1", "--out", str(out),
                 "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    for k in ("starts", "successes", "cells", "demos", "demo_failures", "resynth_hz", "baselines"):
        assert k in r, k
    assert r["starts"] == 1 and r["demos"] == 50 and r["demo_failures"] >= 40
    assert 0 < r["cells"] < 8000 and r["resynth_hz"] > 0
    assert set(r["baselines"]) == {"bc", "bc_success_only", "knn", "open_loop", "sobol"}
    assert all(0 <= b["successes"] <= b["starts"] == 1 for b in r["baselines"].values())
    assert len(r["self_practice"]) == 2
    assert (out / "report.md").read_text().startswith("# Bottle puzzle")
    assert (out / "success.png").stat().st_size > 0
