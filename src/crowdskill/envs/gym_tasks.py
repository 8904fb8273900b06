"""Gymnasium environments, unmodified, as crowdskill tasks.

A :class:`GymTask` says how to read a state from an observation, how to put the
environment in a given start state, the state and control spaces, the goal region and
what counts as success. Any environment with a Box observation and action space fits:

>>> task = GymTask("Pendulum-v1", space, controls, obs_to_state, set_state, goal, success)
>>> env = task.make()
>>> obs, info = task.reset(env, start_state, seed=0)

Two tasks are defined here with the protocol of ``docs/gym-protocol.md``:
``Pendulum-v1`` swing-up and hold, and ``InvertedPendulum-v5`` balance from perturbed
starts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from ..goals import Region
from ..space import StateSpace


@dataclass
class GymTask:
    env_id: str
    space: StateSpace
    controls: StateSpace
    obs_to_state: Callable            # obs -> state (D,)
    set_state: Callable               # (env, state) -> None, after env.reset
    goal: Region
    success: Callable                 # (states (T, D), terminated: bool, steps) -> bool
    steps: int
    demo_start: Callable              # rng -> state
    eval_start: Callable              # rng -> state
    expert: Callable                  # state -> control (C,)

    def make(self, **kw):
        return gym.make(self.env_id, **kw)

    def reset(self, env, state, seed=None):
        env.reset(seed=seed)
        self.set_state(env, np.asarray(state, np.float64))
        return self.observe(env)

    def observe(self, env):
        u = env.unwrapped
        return u._get_obs() if hasattr(u, "_get_obs") else np.asarray(u.state)

    @property
    def dt(self):
        return float(gym.make(self.env_id).unwrapped.dt)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# -- Pendulum-v1 ----------------------------------------------------------------------
def pendulum_expert(state, gain=1.0):
    """Energy pumping, then a discrete LQR (the env's own cost weights) near the top."""
    th, thd = wrap(state[0]), state[1]
    if abs(th) < 0.6 and abs(thd) < 3.0:
        u = -gain * (19.7 * th + 5.26 * thd)
    else:
        E = thd ** 2 / 6 + 5 * np.cos(th)
        u = 2.0 * gain * (5 - E) * np.sign(thd if thd != 0 else 1.0)
    return np.array([np.clip(u, -2.0, 2.0)])


def _pendulum_set(env, s):
    env.unwrapped.state = np.array([wrap(s[0]), s[1]], np.float64)


def _pendulum_success(states, terminated, steps):
    return len(states) >= 40 and bool(np.all(np.abs(wrap(states[-40:, 0])) < 0.1))


def _pendulum_eval_start(rng):
    while True:
        th, thd = rng.uniform(-np.pi, np.pi), rng.uniform(-4, 4)
        if not (abs(wrap(th - np.pi)) < 0.5 and abs(thd) < 0.5):  # outside the demo box
            return np.array([th, thd])


def pendulum_task():
    space = StateSpace(["theta", "theta_dot"], [-np.pi, -8.0], [np.pi, 8.0],
                       units=["rad", "rad/s"], periodic=["theta"])
    controls = StateSpace(["torque"], [-2.0], [2.0], units=["N m"])
    goal = Region(space, {"theta": (-0.1, 0.1), "theta_dot": (-1.0, 1.0)}, name="upright")
    return GymTask(
        "Pendulum-v1", space, controls,
        obs_to_state=lambda o: np.array([np.arctan2(o[1], o[0]), o[2]], np.float64),
        set_state=_pendulum_set, goal=goal, success=_pendulum_success, steps=200,
        demo_start=lambda rng: np.array([wrap(np.pi + rng.uniform(-0.5, 0.5)),
                                         rng.uniform(-0.5, 0.5)]),
        eval_start=_pendulum_eval_start, expert=pendulum_expert)


# -- InvertedPendulum-v5 --------------------------------------------------------------
_IP_K = None


def inverted_pendulum_gain():
    """Discrete LQR gain from a finite-difference linearisation of ``env.step``."""
    global _IP_K
    if _IP_K is None:
        from scipy.linalg import solve_discrete_are
        env = gym.make("InvertedPendulum-v5").unwrapped
        env.reset(seed=0)

        def f(x, u):
            env.set_state(x[:2], x[2:])
            env.do_simulation(np.array([u]), env.frame_skip)
            return np.concatenate([env.data.qpos, env.data.qvel]).copy()
        x0 = np.zeros(4)
        eps = 1e-4
        A = np.stack([(f(x0 + eps * e, 0.0) - f(x0 - eps * e, 0.0)) / (2 * eps)
                      for e in np.eye(4)], axis=1)
        B = ((f(x0, eps) - f(x0, -eps)) / (2 * eps)).reshape(4, 1)
        Q, R = np.diag([1.0, 10.0, 1.0, 1.0]), np.array([[1.0]])
        P = solve_discrete_are(A, B, Q, R)
        _IP_K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A).ravel()
    return _IP_K


def inverted_pendulum_expert(state, gain=1.0):
    return np.array([np.clip(-gain * inverted_pendulum_gain() @ state, -3.0, 3.0)])


def _ip_set(env, s):
    env.unwrapped.set_state(np.asarray(s[:2], np.float64), np.asarray(s[2:], np.float64))


def _ip_success(states, terminated, steps):
    return (not terminated) and len(states) >= 1000


def _ip_eval_start(rng):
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
    return GymTask(
        "InvertedPendulum-v5", space, controls,
        obs_to_state=lambda o: np.asarray(o, np.float64), set_state=_ip_set, goal=goal,
        success=_ip_success, steps=1000,
        demo_start=lambda rng: np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.15, 0.15),
                                         rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)]),
        eval_start=_ip_eval_start, expert=inverted_pendulum_expert)


TASKS = {"Pendulum-v1": pendulum_task, "InvertedPendulum-v5": inverted_pendulum_task}
