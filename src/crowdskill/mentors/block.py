"""Scripted mentors for the block: move it from a start to a target and stop there."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration
from ..envs.block import BlockEnv


def pd_mentor(target_x, kp=6.0, kd=3.0, noise=0.0, rng=None):
    """A PD law toward ``target_x`` (m) with action noise (N, std)."""
    rng = rng or np.random.default_rng()

    def act(state):
        F = kp * (target_x - state[0]) - kd * state[1]
        return np.array([F + noise * rng.normal()])
    return act


def record(env: BlockEnv, policy, start, steps, mentor="scripted", task="block",
           source="scripted", goal=None, seed=None):
    """Run ``policy`` for ``steps`` steps from ``start`` and record a Demonstration
    (outcome: success if the goal, when given, was reached)."""
    obs, _ = env.reset(seed=seed, options={"state": start, "goal": goal})
    ts, xs, us = [], [], []
    reached = False
    for k in range(steps):
        u = np.clip(policy(env.state), -env.max_force, env.max_force)
        ts.append(k * env.dt)
        xs.append(env.state.copy())
        us.append(u)
        obs, r, term, trunc, info = env.step(u)
        reached = reached or term
        if term or trunc:
            break
    ts.append(len(ts) * env.dt)
    xs.append(env.state.copy())
    us.append(np.zeros(1))
    outcome = "unknown" if goal is None else ("success" if reached else "failure")
    return Demonstration(np.array(ts), np.array(xs), np.array(us), mentor=mentor, task=task,
                         source=source, outcome=outcome)
