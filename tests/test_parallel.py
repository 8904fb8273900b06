"""Episodes on Ray workers are the serial run's, episode for episode."""
import hashlib

import numpy as np
import pytest

from crowdskill.envs.block import BlockEnv
from crowdskill.evaluation import evaluate
from crowdskill.evaluation.parallel import RayEpisodes, use
from crowdskill.goals import Region
from crowdskill.library import KnowledgeLibrary
from crowdskill.mentors.block import pd_mentor, record
from crowdskill.synthesis import SkillController


class BlockTask:
    """The block of the paper's Fig. 2 as a harness task (starts: [x, v])."""
    max_steps = 300
    space = BlockEnv().state_space()
    controls = BlockEnv().control_space()

    def make_env(self):
        return BlockEnv()

    def reset(self, env, start, seed=None):
        env.reset(seed=seed, options={"state": start, "goal": [0.8, 0.0]})
        return env.state

    def step(self, env, u):
        _, r, term, trunc, info = env.step(u)
        return env.state, r, term, trunc, info

    def success(self, states, terminated, truncated, info):
        return bool(terminated)

    def dt(self, env):
        return env.dt


def h(a):
    return hashlib.sha1(np.ascontiguousarray(a, np.float64).tobytes()).hexdigest()


@pytest.fixture(scope="module")
def ray_runner():
    import sys

    from ray import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    r = RayEpisodes(workers=2)
    yield r
    r.close()


def block_library(n, seed):
    """A block library from ``n`` noisy PD mentors' demonstrations (``seed``)."""
    env = BlockEnv()
    rng = np.random.default_rng(seed)
    lib = KnowledgeLibrary(env.state_space(), env.control_space(), cell_size=0.05,
                           segment_points=5)
    for i in range(n):
        a, b = rng.uniform(0.05, 0.95, 2)
        lib.add(record(env, pd_mentor(b, kp=rng.uniform(3, 8), kd=rng.uniform(2, 4),
                                      noise=0.4, rng=rng), [a, 0.0], 100, seed=i))
    return lib


def test_ray_episodes_are_the_serial_episodes(ray_runner):
    lib = block_library(30, seed=0)
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    pols = {"crowdskill": SkillController(lib, goal, replan_period=0.0)}
    starts = [[0.5, 0.4], [0.2, 0.2], [0.3, -0.3], [0.6, 0.0], [0.1, 0.1]]
    task = BlockTask()
    serial, se = evaluate(task, pols, starts, seed=5, keep=True)
    use(ray_runner)
    try:
        par, pe = evaluate(task, pols, starts, seed=5, keep=True)
    finally:
        use(None)
    assert [h(e.controls) for e in se["crowdskill"]] == [h(e.controls) for e in pe["crowdskill"]]
    assert serial["crowdskill"].solved == par["crowdskill"].solved
    assert serial["crowdskill"].modes == par["crowdskill"].modes
    assert serial["crowdskill"].successes > 0  # the episodes compared are real ones


def test_a_practice_round_on_ray_grows_the_library_the_serial_round_grows(ray_runner):
    """Self-practice runs its attempts through the harness, so on Ray workers too; the
    round's controller plans on the library as the round began, so the attempts, and the
    library they leave, are the serial round's."""
    from crowdskill.jobs.self_practice import practice_round
    env = BlockEnv()
    task = BlockTask()
    goal = Region(env.state_space(), {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    starts = [[0.5, 0.4], [0.2, 0.2], [0.3, -0.3], [0.6, 0.0], [0.1, 0.1], [0.4, 0.0]]

    class Counted:  # says whether the round went through the runner
        calls = 0

        def evaluate(self, *a, **kw):
            Counted.calls += 1
            return ray_runner.evaluate(*a, **kw)

    def grown(runner):
        lib = block_library(12, seed=1)
        before = lib.stats()["demonstrations"]
        use(runner)
        try:
            eps, _ = practice_round(task, lib, SkillController(lib, goal), starts, "block")
        finally:
            use(None)
        segs = [(s.src, s.dst, h(s.states)) for s in lib.segments()]
        return lib.stats()["demonstrations"] - before, [h(e.controls) for e in eps], segs

    serial, par = grown(None), grown(Counted())
    assert Counted.calls == 1
    assert serial[0] == len(starts)
    assert serial == par
