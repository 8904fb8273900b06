"""Gymnasium environments, unmodified, as crowdskill tasks (``docs/gym-protocol.md``).

A :class:`GymTask` implements the evaluation harness's task protocol
(:mod:`crowdskill.evaluation.episodes`): ``make_env()``, ``reset(env, start, seed) ->
state``, ``step(env, u) -> (state, reward, terminated, truncated, info)``,
``success(states, terminated, truncated, info)``, ``dt(env)`` and ``max_steps``. Any
environment with a Box action space fits; only the environment, the state and control
spaces and the goal are required:

>>> import numpy as np
>>> from crowdskill.goals import Region
>>> from crowdskill.space import StateSpace
>>> space = StateSpace(["position", "velocity"], [-1.2, -0.07], [0.6, 0.07])
>>> controls = StateSpace(["force"], [-1.0], [1.0])
>>> goal = Region(space, {"position": (0.45, 0.6)})
>>> task = GymTask("MountainCarContinuous-v0", space, controls, goal,
...                set_state=lambda env, s: setattr(env.unwrapped, "state", np.array(s)))
>>> env = task.make_env()
>>> state = task.reset(env, np.array([-0.5, 0.0]), seed=0)
>>> state, reward, terminated, truncated, info = task.step(env, np.array([1.0]))
>>> task.dt(env), task.max_steps   # no env.dt here: 1 / metadata["render_fps"]
(0.03333333333333333, 999)

A :class:`TaskDescription` adds what an evaluation needs besides the task: a crowd (a
way to get demonstrations, per seed), start samplers and the dimensions no method may
use. ``crowdskill eval gym --task module:function`` takes a function that returns one.

Two tasks are defined here, with the protocol of ``docs/gym-protocol.md``:
``Pendulum-v1`` swing-up and hold, and ``InvertedPendulum-v5`` balance from perturbed
starts; their crowds are in :mod:`crowdskill.mentors.gym_crowds`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np

from ..goals import Region
from ..space import StateSpace, wrap_angle


# -- success rules: (states (T, D), terminated, truncated, info) -> bool -------------------
def _with_final(states, info):
    S = np.atleast_2d(np.asarray(states, np.float64))
    last = (info or {}).get("state")
    return S if last is None else np.vstack([S, np.asarray(last, np.float64)[None]])


def reached(region):
    """Success when some state of the episode lies in ``region``, the state after the
    final step (``info["state"]``) included."""
    def rule(states, terminated, truncated, info):
        return bool(region.contains(_with_final(states, info)).any())
    rule.__doc__ = f"some state in {region.name}"
    return rule


def held(region, steps):
    """Success when each of the last ``steps`` states lies in ``region``."""
    def rule(states, terminated, truncated, info):
        S = np.atleast_2d(np.asarray(states, np.float64))
        return len(S) >= steps and bool(region.contains(S[-steps:]).all())
    rule.__doc__ = f"the last {steps} states in {region.name}"
    return rule


def survived(steps):
    """Success when the episode ran ``steps`` steps without terminating."""
    def rule(states, terminated, truncated, info):
        return (not terminated) and len(states) >= steps
    rule.__doc__ = f"{steps} steps without termination"
    return rule


@dataclass
class GymTask:
    """A Gymnasium environment as a crowdskill task (the harness's task protocol).

    Required: ``env`` (a Gymnasium id or a factory returning an environment), ``space``
    and ``controls`` (:class:`StateSpace`), ``goal`` (a :class:`Region`).

    Optional:
    ``success(states, terminated, truncated, info) -> bool``: default :func:`reached`
    of the goal. ``max_steps``: default the environment's ``max_episode_steps``, else
    1000 (``make_env`` sets the time limit to it). ``obs_to_state(obs) -> state``:
    default the observation itself. ``set_state(env, state)``, called after
    ``env.reset(seed)``: without it a start is a reset seed (an int) and the episode
    starts where ``env.reset(seed=start)`` puts it. ``observe(env) -> obs`` after
    ``set_state``: default ``env.unwrapped._get_obs()``, else ``env.unwrapped.state``.
    ``control_period`` (seconds per step): default ``env.unwrapped.dt``; an environment
    without ``dt`` gets ``1 / env.metadata["render_fps"]``, else 1.0 (the period only sets
    the time the policies are given, ``t = k * dt``). ``name``: default the env id.
    """

    env: str | Callable
    space: StateSpace
    controls: StateSpace
    goal: Region
    success: Callable | None = None
    max_steps: int | None = None
    obs_to_state: Callable | None = None
    set_state: Callable | None = None
    observe: Callable | None = None
    control_period: float | None = None
    name: str | None = None
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.space, StateSpace) or not isinstance(self.controls, StateSpace):
            raise TypeError("space and controls must be StateSpace objects")
        if not isinstance(self.goal, Region):
            raise TypeError("goal must be a crowdskill.goals.Region")
        if self.success is None:
            self.success = reached(self.goal)
        if self.obs_to_state is None:
            self.obs_to_state = _identity
        if self.max_steps is None:
            spec = None
            if isinstance(self.env, str):
                spec = gym.spec(self.env)
            else:
                e = self.env(**self.env_kwargs)
                spec = getattr(e, "spec", None)
                e.close()
            self.max_steps = int(getattr(spec, "max_episode_steps", None) or 1000)
        self.max_steps = int(self.max_steps)
        if self.name is None:
            self.name = self.env if isinstance(self.env, str) else getattr(
                self.env, "__name__", type(self.env).__name__)

    @property
    def env_id(self):
        return self.name

    # -- the harness's task protocol ----------------------------------------------------
    def make_env(self):
        if isinstance(self.env, str):
            return gym.make(self.env, max_episode_steps=self.max_steps, **self.env_kwargs)
        return self.env(**self.env_kwargs)

    make = make_env  # the name before the harness

    def reset(self, env, start, seed=None):
        """Put ``env`` in ``start`` (a state, via ``set_state``; or, a scalar, a reset
        seed) and return the state."""
        if np.ndim(start) == 0:
            obs, _ = env.reset(seed=int(start))
            return self.obs_to_state(obs)
        if self.set_state is None:
            raise ValueError(f"{self.name}: a start state needs set_state; without it a start "
                             "is a reset seed (an int)")
        env.reset(seed=seed)
        self.set_state(env, np.asarray(start, np.float64))
        return self.obs_to_state(self._observe(env))

    def _observe(self, env):
        if self.observe is not None:
            return self.observe(env)
        u = env.unwrapped
        return u._get_obs() if hasattr(u, "_get_obs") else np.asarray(u.state)

    def step(self, env, u):
        """One step; ``info["state"]`` is the state after it (success rules see it)."""
        a = env.action_space
        act = np.clip(np.asarray(u, np.float64).reshape(a.shape), a.low, a.high).astype(a.dtype)
        obs, r, term, trunc, info = env.step(act)
        state = self.obs_to_state(obs)
        info = dict(info)
        info["state"] = state
        return state, float(r), bool(term), bool(trunc), info

    def dt(self, env=None):
        """Seconds per step: ``control_period``, else ``env.unwrapped.dt``, else
        1 / ``metadata["render_fps"]``, else 1.0."""
        if self.control_period is not None:
            return float(self.control_period)
        close = env is None
        env = env if env is not None else self.make_env()
        try:
            d = getattr(env.unwrapped, "dt", None)
            if d is not None:
                return float(d)
            fps = (getattr(env, "metadata", None) or {}).get("render_fps")
            return 1.0 / float(fps) if fps else 1.0
        finally:
            if close:
                env.close()


def _identity(obs):
    return np.asarray(obs, np.float64).reshape(-1)


@dataclass
class TaskDescription:
    """What ``crowdskill eval gym`` needs besides the task (``docs/gym-protocol.md``).

    ``task``: a :class:`GymTask`. ``crowd(seed) -> [Demonstration]``: the crowd of a
    seed (tuning uses other seeds than the evaluation, so seeds should give different
    crowds of the same kind). ``starts(rng) -> start``: evaluation and tuning starts
    (states, or reset seeds when the task has no ``set_state``); default reset seeds.
    ``tuning_starts``: default ``starts``. ``ignore``: state names no method may use.
    ``segment_oracle(demo, segment_points) -> bool per segment``: optional; marks the
    segments that are right, for an upper bound (BC and k-NN on them alone).
    """

    task: GymTask
    crowd: Callable
    starts: Callable | None = None
    tuning_starts: Callable | None = None
    name: str | None = None
    crowd_name: str = "crowd"
    ignore: tuple = ()
    segment_oracle: Callable | None = None
    notes: str = ""

    def __post_init__(self):
        if not isinstance(self.task, GymTask):
            raise TypeError("task must be a GymTask")
        if not callable(self.crowd):
            raise TypeError("crowd must be a function seed -> list of Demonstrations")
        if self.starts is None:
            if self.task.set_state is not None:
                raise ValueError("a task with set_state needs a starts(rng) sampler")
            self.starts = reset_seed
        if self.tuning_starts is None:
            self.tuning_starts = self.starts
        self.name = self.name or self.task.name
        self.ignore = tuple(self.ignore)
        for n in self.ignore:
            if n not in self.task.space.names:
                raise ValueError(f"ignored dimension {n!r} is not a state name")


def reset_seed(rng):
    """A start that is a reset seed (the environment's own initial-state distribution)."""
    return int(rng.integers(0, 2 ** 31 - 1))


# -- Pendulum-v1 ----------------------------------------------------------------------
def _pendulum_set(env, s):
    env.unwrapped.state = np.array([wrap_angle(s[0]), s[1]], np.float64)


def pendulum_eval_start(rng):
    """θ uniform in (−π, π), θ̇ ± 4, outside the demonstration-start box."""
    while True:
        th, thd = rng.uniform(-np.pi, np.pi), rng.uniform(-4, 4)
        if not (abs(wrap_angle(th - np.pi)) < 0.5 and abs(thd) < 0.5):
            return np.array([th, thd])


def pendulum_task():
    space = StateSpace(["theta", "theta_dot"], [-np.pi, -8.0], [np.pi, 8.0],
                       units=["rad", "rad/s"], periodic=["theta"])
    controls = StateSpace(["torque"], [-2.0], [2.0], units=["N m"])
    goal = Region(space, {"theta": (-0.1, 0.1), "theta_dot": (-1.0, 1.0)}, name="upright")
    up = Region(space, {"theta": (-0.1, 0.1)}, name="|theta| < 0.1")
    return GymTask("Pendulum-v1", space, controls, goal, success=held(up, 40), max_steps=200,
                   obs_to_state=lambda o: np.array([np.arctan2(o[1], o[0]), o[2]], np.float64),
                   set_state=_pendulum_set)


# -- InvertedPendulum-v5 --------------------------------------------------------------
def _ip_set(env, s):
    env.unwrapped.set_state(np.asarray(s[:2], np.float64), np.asarray(s[2:], np.float64))


def inverted_pendulum_eval_start(rng):
    """Cart ±0.5, pole ±0.15, velocities ±0.5, outside the demonstration-start box."""
    while True:
        s = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.15, 0.15),
                      rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)])
        if not (abs(s[0]) < 0.1 and abs(s[1]) < 0.15 and np.all(np.abs(s[2:]) < 0.3)):
            return s


def inverted_pendulum_task():
    space = StateSpace(["x", "theta", "x_dot", "theta_dot"], [-1.0, -0.25, -3.0, -5.0],
                       [1.0, 0.25, 3.0, 5.0], units=["m", "rad", "m/s", "rad/s"],
                       tolerance=0.5)
    controls = StateSpace(["force"], [-3.0], [3.0], units=["N"])
    goal = Region(space, {"x": (-0.5, 0.5), "theta": (-0.05, 0.05)}, name="balanced")
    return GymTask("InvertedPendulum-v5", space, controls, goal, success=survived(1000),
                   max_steps=1000, set_state=_ip_set)


TASKS = {"Pendulum-v1": pendulum_task, "InvertedPendulum-v5": inverted_pendulum_task}
EVAL_STARTS = {"Pendulum-v1": pendulum_eval_start,
               "InvertedPendulum-v5": inverted_pendulum_eval_start}
