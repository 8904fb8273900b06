"""OGBench's puzzle (lights out on a grid of buttons, 3x3 or 4x4) as a crowdskill task.

The observation is 19 + 4 K dimensions for K buttons: joint positions (6) and velocities
(6); the effector's position (m, less (0.425, 0, 0), times 10), its yaw as cos and sin,
the gripper's opening (times 3) and contact; then per button its state one-hot (2), its
joint's depth (times 120) and velocity. Pressing a button toggles it and its four
neighbours. The control is the arm's 5-D relative command in [-1, 1]; the data's oracle
keeps the gripper closed. Success is the environment's own ``info["success"]``: every
button in the goal's state.

The state is the observation as the environment lays it out (:func:`layout`: the
effector's pose, the gripper, each button's state 0 or 1), and the task's events are
found in the dataset by :class:`~crowdskill.event_finder.EventFinder`, which knows only
that the goal is on the buttons' states (:meth:`PuzzleTask.fit_phases`): what each
press changes, where the effector is when it happens, and so which dimensions the one
skill library is over. This module holds only what the environment defines.
"""
from __future__ import annotations

import numpy as np

from ..event_finder import EventFinder
from ..goals import Region
from ..space import StateSpace
from .ogbench import SeededGlobalRandom, make_env, spec

ARM = ("eff_x", "eff_y", "eff_z", "eff_yaw", "gripper_opening", "gripper_contact")
_ARM_BOUNDS = ((-2.5, 2.5), (-4.0, 4.0), (-0.5, 4.0), (-np.pi, np.pi), (0.0, 3.0), (0.0, 1.0))
SIZES = {"puzzle-3x3-v0": (3, 3), "puzzle-4x4-v0": (4, 4)}


def layout(obs, n_buttons):
    """The observation (..., 19 + 4 K) as (..., 6 + K): the effector's position, its yaw
    (rad), the gripper's opening and contact, each button's state (0 or 1)."""
    O = np.asarray(obs, np.float64)
    buttons = O[..., 20:19 + 4 * n_buttons:4]   # each one-hot's second entry
    return np.concatenate([O[..., 12:15], np.arctan2(O[..., 16], O[..., 15])[..., None],
                           O[..., 17:19], buttons], axis=-1)


def press(states, i, rows, cols):
    """Button states (K,) after pressing button ``i`` (the environment's rule: it and its
    four neighbours toggle)."""
    s = np.array(states, np.int64)
    r, c = divmod(int(i), cols)
    for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
        if 0 <= r + dr < rows and 0 <= c + dc < cols:
            s[(r + dr) * cols + c + dc] ^= 1
    return s


class PuzzleTask:
    """A puzzle play dataset's environment as an evaluation task (the harness's task
    protocol, :mod:`crowdskill.evaluation.episodes`). A start is a task id (1-5, the
    official evaluation tasks) or ``{"init_button_states", "goal_button_states"}``
    (tasks of our own drawing); ``episode_goal(env)`` is the goal the last reset gave,
    as a :class:`Region` over the buttons' states. ``events``: what
    :meth:`fit_phases` found (an :class:`~crowdskill.event_finder.EventModel`)."""

    maze_map = None
    PHASES = ("data",)
    plot_dims = ("eff_x", "eff_y")   # the effector's path over the buttons

    def __init__(self, dataset, phases="data"):
        if phases not in self.PHASES:
            raise ValueError(f"the puzzle's events are found in its data: phases must be "
                             f"one of {self.PHASES}, got {phases!r}")
        self.dataset = dataset
        self.spec = spec(dataset)
        self.rows, self.cols = SIZES[self.spec.env_id]
        self.n_buttons = self.rows * self.cols
        self.goal_dims = tuple(f"button_{i}" for i in range(self.n_buttons))
        b = np.array(list(_ARM_BOUNDS) + [(0.0, 1.0)] * self.n_buttons)
        self.space = StateSpace(ARM + self.goal_dims, b[:, 0], b[:, 1], periodic=("eff_yaw",))
        self.controls = StateSpace(["dx", "dy", "dz", "dyaw", "dgrip"], [-1.0] * 5, [1.0] * 5)
        self.phase_source = phases
        self.phases = self.events = self.phase_report = None
        self._events_of = None
        env = make_env(self.spec.env_id)
        self.max_steps = int(env.spec.max_episode_steps)
        self._dt = float(env.unwrapped.control_timestep())
        env.close()
        self.goal = None

    def make_env(self):
        return make_env(self.spec.env_id)

    def fit_phases(self, demos):
        """The events of ``demos`` (in this task's state):
        :class:`~crowdskill.event_finder.EventFinder` on the buttons' states; sets
        ``events``, ``phases`` (the one skill) and ``phase_report``. The same ``demos``
        again are not searched again."""
        if demos is not self._events_of:
            finder = EventFinder(self.goal_dims).fit(self.space, demos)
            self.events, self.phases = finder.model_, finder.phases_
            self.phase_report = finder.report_
            self._events_of = demos
        return self

    def reset(self, env, start, seed=None):
        opts = ({"task_id": int(start)} if np.isscalar(start) else
                {"task_info": {k: np.asarray(v, np.int64) for k, v in start.items()}})
        with SeededGlobalRandom(seed):
            ob, info = env.reset(seed=seed, options=opts)
        # the goal observation's buttons (its arm part is of random settling steps)
        self.goal = self.goal_region(np.rint(self.observe(info["goal"])[len(ARM):]))
        return self.observe(ob)

    def observe(self, ob):
        return layout(ob, self.n_buttons)

    def episode_goal(self, env=None):
        return self.goal

    def goal_region(self, button_states):
        """Every button in ``button_states`` (K,) (0 or 1), wherever the arm is."""
        g = np.asarray(button_states, np.int64)
        return Region(self.space, {n: (v - 0.5, v + 0.5) for n, v in zip(self.goal_dims, g)},
                      name="buttons " + "".join(map(str, g)))

    def tuning_sampler(self):
        """``sampler(rng) -> start``: random button states, and as the goal those after
        pressing each button with probability one half (a goal the presses can reach,
        which on 4x4 not every pattern is)."""
        def sample(rng):
            while True:
                init = rng.integers(0, 2, self.n_buttons)
                goal = init
                for i in np.flatnonzero(rng.random(self.n_buttons) < 0.5):
                    goal = press(goal, i, self.rows, self.cols)
                if (goal != init).any():
                    return {"init_button_states": init.tolist(),
                            "goal_button_states": goal.tolist()}
        return sample

    def step(self, env, u):
        ob, r, term, trunc, info = env.step(np.asarray(u, np.float32))
        return self.observe(ob), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success", False))

    def dt(self, env=None):
        return self._dt
