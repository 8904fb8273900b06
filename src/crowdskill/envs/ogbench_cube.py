"""OGBench's cube-single manipulation environment as a crowdskill task.

The observation is 28-D: joint positions (6) and velocities (6); the effector's position
(m, less (0.425, 0, 0), times 10), its yaw as cos and sin, the gripper's opening (times
3) and contact; the cube's position (scaled like the effector's), quaternion (4) and yaw
as cos and sin. The task's state keeps the 11 dimensions the oracle's plan depends on
(effector pose, gripper opening, cube position and yaw): joint velocities differ between
passes through the same pose and would split cells for no reason. The control is the
arm's 5-D relative command in [-1, 1]. Success is the environment's own
``info["success"]``: the cube within 0.04 m (0.4 observation units) of the task's target.
The goal a policy may use is ``info["goal"]`` from the reset, a full 28-D observation of
the scene at the goal, taken after two settling steps; its cube position is the target
to within the settling's motion (the test checks the region against the success flag).
"""
from __future__ import annotations

import numpy as np

from ..goals import Region
from ..space import StateSpace
from .ogbench import SeededGlobalRandom, make_env, spec

# observation index, name, (low, high) in observation units
STATE = (
    (12, "effector_x", (-2.5, 2.5)), (13, "effector_y", (-4.0, 4.0)),
    (14, "effector_z", (-0.5, 4.0)), (15, "effector_cos_yaw", (-1.0, 1.0)),
    (16, "effector_sin_yaw", (-1.0, 1.0)), (17, "gripper_opening", (0.0, 3.0)),
    (19, "cube_x", (-2.5, 2.5)), (20, "cube_y", (-4.0, 4.0)), (21, "cube_z", (-0.5, 4.0)),
    (26, "cube_cos_yaw", (-1.0, 1.0)), (27, "cube_sin_yaw", (-1.0, 1.0)),
)
STATE_DIMS = np.array([i for i, _, _ in STATE])
CUBE_POS = (19, 20, 21)        # where the goal is, in the observation
GOAL_TOLERANCE = 0.4           # 0.04 m in observation units


class CubeTask:
    """A cube play dataset's environment as an evaluation task (the harness's task
    protocol, :mod:`crowdskill.evaluation.episodes`). A start is a task id (1-5, the
    official evaluation tasks) or ``{"init_xyzs", "goal_xyzs"}`` in metres (tasks of our
    own drawing); ``episode_goal(env)`` is the goal the last reset gave, as a
    :class:`Region` over the cube's position."""

    state_dims = STATE_DIMS
    goal_dims = ("cube_x", "cube_y", "cube_z")
    maze_map = None

    def __init__(self, dataset):
        self.dataset = dataset
        self.spec = spec(dataset)
        self.space = StateSpace([n for _, n, _ in STATE], [b[0] for _, _, b in STATE],
                                [b[1] for _, _, b in STATE])
        self.controls = StateSpace(["dx", "dy", "dz", "dyaw", "dgrip"], [-1.0] * 5, [1.0] * 5)
        env = make_env(self.spec.env_id)
        self.max_steps = int(env.spec.max_episode_steps)
        self._dt = float(env.unwrapped.control_timestep())
        env.close()
        self.goal = None

    def make_env(self):
        return make_env(self.spec.env_id)

    def reset(self, env, start, seed=None):
        opts = ({"task_id": int(start)} if np.isscalar(start) else
                {"task_info": {k: np.asarray(v, np.float64) for k, v in start.items()}})
        # The goal observation is taken after two random settling steps that sample a
        # fresh, unseeded action space (OGBench builds one per access): its arm part
        # varies between runs; the cube's position, all the goal region uses, barely.
        with SeededGlobalRandom(seed):
            ob, info = env.reset(seed=seed, options=opts)
        self.goal = self.goal_region(np.asarray(info["goal"], np.float64)[list(CUBE_POS)])
        return self.observe(ob)

    def observe(self, ob):
        """The task's state (11,) of an observation (28,) (or rows of them)."""
        return np.asarray(ob, np.float64)[..., STATE_DIMS]

    def episode_goal(self, env=None):
        return self.goal

    def goal_region(self, cube_xyz):
        """The success region: the cube within the tolerance of ``cube_xyz`` (observation
        units), whatever the arm does."""
        c = np.asarray(cube_xyz, np.float64)
        r = GOAL_TOLERANCE
        cols = [self.space.names.index(n) for n in self.goal_dims]
        return Region(self.space, {n: (v - r, v + r) for n, v in zip(self.goal_dims, c)},
                      predicate=lambda S: ((S[:, cols] - c) ** 2).sum(1) <= r * r,
                      name=f"cube within {r:g} of ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f})")

    def step(self, env, u):
        ob, r, term, trunc, info = env.step(np.asarray(u, np.float32))
        return self.observe(ob), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success", False))

    def dt(self, env=None):
        return self._dt
