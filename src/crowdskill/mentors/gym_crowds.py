"""Simulated crowds for the Gymnasium tasks: 10 mentors x 5 demonstrations.

- ``noisy``: each mentor is the scripted expert degraded by action noise, reaction
  delay, a biased gain and giving up early.
- ``partial``: no demonstration shows the whole skill. Pendulum: "pumpers" swing up but
  never balance (they keep pumping, or push the wrong way at the top), "balancers" start
  near the top and balance 1-4 s, then quit, and "wrong-strategy" mentors pump the wrong
  way at low speed or spin over the top. InvertedPendulum: mentors who recover only when
  the pole leans to their own side and do nothing, or push the wrong way, on the other.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from ..demonstrations import Demonstration
from ..envs.gym_tasks import GymTask, wrap


class Mentor:
    """A policy with human-like faults. ``strategy(state) -> control`` is the intent;
    ``noise`` is the action-noise std as a fraction of the control range, ``delay`` the
    reaction delay in steps, ``quit_after`` the step after which it stops acting."""

    def __init__(self, name, strategy, umax, noise=0.0, delay=0, quit_after=None, rng=None):
        self.name, self.strategy, self.umax = name, strategy, float(umax)
        self.noise, self.delay, self.quit_after = noise, int(delay), quit_after
        self.rng = rng or np.random.default_rng()

    def run(self, task: GymTask, env, start, seed, source="scripted"):
        obs = task.reset(env, start, seed=seed)
        seen = deque(maxlen=self.delay + 1)
        ts, xs, us = [], [], []
        terminated = False
        dt = env.unwrapped.dt
        for k in range(task.steps):
            x = task.obs_to_state(obs)
            seen.append(x)
            if self.quit_after is not None and k >= self.quit_after:
                u = np.zeros(1)
            else:
                u = self.strategy(seen[0]) + self.noise * 2 * self.umax * self.rng.normal(size=1)
            u = np.clip(u, -self.umax, self.umax)
            ts.append(k * dt)
            xs.append(x)
            us.append(u)
            obs, _, terminated, truncated, _ = env.step(u.astype(np.float32))
            if terminated:
                break
        X = np.array(xs)
        ok = task.success(X, terminated, len(X))
        X = np.clip(task.space.wrap(X), task.space.low, task.space.high)
        return Demonstration(np.array(ts), X, np.array(us), mentor=self.name, task=task.env_id,
                             source=source, outcome="success" if ok else "failure")


# per task (noise max, delay max, gain spread, quitting probability): tuned so that
# 70-85 % of the demonstrations fail, as in the paper's crowd (43 of 50)
NOISY_FAULTS = {"Pendulum-v1": (0.4, 3, 0.5, 0.7), "InvertedPendulum-v5": (0.15, 1, 0.3, 0.5)}


def noisy_crowd(task, rng):
    noise_max, delay_max, spread, quit_p = NOISY_FAULTS.get(task.env_id, (0.3, 2, 0.4, 0.5))
    out = []
    for i in range(10):
        gain = rng.uniform(1 - spread, 1 + spread)
        out.append((Mentor(f"noisy-{i}", lambda s, g=gain: task.expert(s, gain=g),
                           task.controls.high[0], noise=rng.uniform(0.02, noise_max),
                           delay=int(rng.integers(0, delay_max + 1)),
                           quit_after=int(rng.integers(task.steps // 4, task.steps))
                           if rng.random() < quit_p else None, rng=rng), task.demo_start))
    return out


def _pump(s, sign=1.0, target=5.0):
    th, thd = wrap(s[0]), s[1]
    E = thd ** 2 / 6 + 5 * np.cos(th)
    return np.array([np.clip(2.0 * sign * (target - E) * np.sign(thd if thd else 1.0), -2, 2)])


def partial_pendulum(task, rng):
    out = []
    for i in range(4):  # pumpers: never balance
        wrong_top = i % 2 == 1

        def pumper(s, wrong_top=wrong_top):
            th, thd = wrap(s[0]), s[1]
            if wrong_top and abs(th) < 0.6 and abs(thd) < 3:
                return np.array([np.clip(19.7 * th + 5.26 * thd, -2, 2)])  # pushes it over
            return _pump(s)
        out.append((Mentor(f"pumper-{i}", pumper, 2.0, noise=rng.uniform(0.05, 0.15), rng=rng),
                    task.demo_start))
    for i in range(3):  # balancers: from near the top, for 1-4 s, then quit
        out.append((Mentor(f"balancer-{i}", lambda s: task.expert(s), 2.0,
                           noise=rng.uniform(0.05, 0.15),
                           quit_after=int(rng.integers(20, 81)), rng=rng),
                    lambda r: np.array([r.uniform(-0.4, 0.4), r.uniform(-1.0, 1.0)])))
    for i in range(3):  # wrong strategies
        if i < 2:
            def wrong(s):
                p = _pump(s)
                return -p if abs(s[1]) < 1.5 else p
        else:
            def wrong(s):
                return _pump(s, target=7.5)  # too much energy: spins over the top
        out.append((Mentor(f"wrong-{i}", wrong, 2.0, noise=rng.uniform(0.05, 0.15), rng=rng),
                    task.demo_start))
    return out


def partial_inverted_pendulum(task, rng):
    out = []
    for i in range(10):
        side = 1.0 if i % 2 == 0 else -1.0
        push_wrong = i % 4 >= 2

        def one_sided(s, side=side, push_wrong=push_wrong):
            u = task.expert(s)
            if np.sign(s[1]) == side:
                return u
            return -u if push_wrong else np.zeros(1)
        out.append((Mentor(f"{'left' if side < 0 else 'right'}-{i}", one_sided, 3.0,
                           noise=rng.uniform(0.05, 0.15), rng=rng), task.demo_start))
    return out


def crowd_demonstrations(task, kind, seed=0, per_mentor=5):
    """The crowd's 50 demonstrations (10 mentors x ``per_mentor``), in the order
    mentors took turns."""
    rng = np.random.default_rng(seed)
    if kind == "noisy":
        mentors = noisy_crowd(task, rng)
    elif task.env_id.startswith("Pendulum"):
        mentors = partial_pendulum(task, rng)
    else:
        mentors = partial_inverted_pendulum(task, rng)
    env = task.make()
    demos = []
    for rep in range(per_mentor):
        for m, start in mentors:
            demos.append(m.run(task, env, start(rng), seed=int(rng.integers(1 << 30))))
    return demos
