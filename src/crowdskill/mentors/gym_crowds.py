"""Simulated crowds for Gymnasium tasks (``docs/gym-protocol.md``): 10 mentors x 5
demonstrations for the two built-in tasks, and the pieces a user's task module can use
(:class:`Mentor`, :func:`record`, :func:`scripted_crowd`).

- ``noisy``: each mentor is the scripted expert degraded by action noise, reaction
  delay, a biased gain and giving up early.
- ``partial``: no demonstration shows the whole skill, and every one fails. Pendulum:
  "pumpers" swing up but never balance (they keep pumping, or push the wrong way at the
  top), "balancers" start near the top and balance 1-4 s, then quit, and
  "wrong-strategy" mentors pump the wrong way at low speed or spin over the top.
  InvertedPendulum (the rule in ``docs/gym-protocol.md``): "quitters" balance for 1-6 s
  and let go; "one-sided" mentors recover only when the pole leans to their side and do
  nothing, or push the wrong way, on the other.
"""
from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np

from ..demonstrations import Demonstration
from ..cells import segment_bounds
from ..envs.gym_tasks import EVAL_STARTS, TASKS, GymTask, TaskDescription
from ..space import wrap_angle


class Mentor:
    """A policy with human-like faults. ``strategy(state) -> control`` is the intent;
    ``noise`` is the action-noise std as a fraction of the control range, ``delay`` the
    reaction delay in steps, ``quit_after`` the step after which it stops acting (zero
    control; a callable ``rng -> step`` draws it per demonstration). ``umax``: the
    control bound (default: the task's)."""

    def __init__(self, name, strategy, umax=None, noise=0.0, delay=0, quit_after=None,
                 rng=None):
        self.name, self.strategy = name, strategy
        self.umax = None if umax is None else float(umax)
        self.noise, self.delay, self.quit_after = noise, int(delay), quit_after
        self.rng = rng or np.random.default_rng()

    def run(self, task: GymTask, env, start, seed, source="scripted"):
        lo, hi = task.controls.low, task.controls.high
        if self.umax is not None:
            lo, hi = -self.umax * np.ones_like(lo), self.umax * np.ones_like(hi)
        quit_after = self.quit_after(self.rng) if callable(self.quit_after) else self.quit_after
        seen = deque(maxlen=self.delay + 1)

        def act(x, k):
            seen.append(x)
            if quit_after is not None and k >= quit_after:
                return np.zeros(len(lo))
            return self.strategy(seen[0]) + self.noise * (hi - lo) * self.rng.normal(size=len(lo))
        return record(task, env, act, start, seed, mentor=self.name, source=source)


def record(task: GymTask, env, policy, start, seed=None, mentor="scripted", source="scripted"):
    """Run ``policy(state, step) -> control`` from ``start`` until the task terminates,
    is truncated or reaches ``max_steps``; the Demonstration's outcome is the task's
    success. States are wrapped and clipped into the state space's range (a mentor's
    data is what the library can take). A demonstration that ends in a terminal success
    (terminated, and the task's success) keeps the state it ended in, with a zero
    control: where a goal ends the episode, that state is the goal's only data."""
    x = task.reset(env, start, seed)
    dt = task.dt(env)
    ts, xs, us = [], [], []
    term = trunc = False
    info = {}
    for k in range(task.max_steps):
        u = np.clip(np.asarray(policy(x, k), np.float64).reshape(-1), task.controls.low,
                    task.controls.high)
        ts.append(k * dt)
        xs.append(x)
        us.append(u)
        x, _, term, trunc, info = task.step(env, u)
        if term or trunc:
            break
    X = np.array(xs)
    ok = bool(task.success(X, term, trunc, info))
    if ok and term:  # a terminal success: keep the state it ended in (the goal's data)
        ts.append(len(ts) * dt)
        X = np.vstack([X, np.asarray(x, np.float64)[None]])
        us.append(np.zeros(task.controls.dim))
    X = np.clip(task.space.wrap(X), task.space.low, task.space.high)
    return Demonstration(np.array(ts), X, np.array(us), mentor=mentor, task=task.name,
                         source=source, outcome="success" if ok else "failure")


def scripted_crowd(task, mentors, start, rng, per_mentor=5):
    """``per_mentor`` demonstrations of each mentor, mentors taking turns; ``mentors``
    is a list of :class:`Mentor` (all starting from ``start(rng)``) or of
    ``(Mentor, start)`` pairs."""
    pairs = [m if isinstance(m, tuple) else (m, start) for m in mentors]
    env = task.make_env()
    demos = []
    for _ in range(per_mentor):
        for m, st in pairs:
            demos.append(m.run(task, env, st(rng), seed=int(rng.integers(1 << 30))))
    env.close()
    return demos


# -- the experts ------------------------------------------------------------------------
def pendulum_expert(state, gain=1.0):
    """Energy pumping, then a discrete LQR (the env's own cost weights) near the top."""
    th, thd = wrap_angle(state[0]), state[1]
    if abs(th) < 0.6 and abs(thd) < 3.0:
        u = -gain * (19.7 * th + 5.26 * thd)
    else:
        E = thd ** 2 / 6 + 5 * np.cos(th)
        u = 2.0 * gain * (5 - E) * np.sign(thd if thd != 0 else 1.0)
    return np.array([np.clip(u, -2.0, 2.0)])


_LQR = {}


def mujoco_lqr(env_id, Q, R, eps=1e-4):
    """``(K, P)``: the discrete LQR gain (u = -K x) and Riccati solution of a central
    finite-difference linearisation, about the zero state and control, of one step of a
    Gymnasium MuJoCo environment with a scalar control (state x = [qpos, qvel]). Cached."""
    key = (env_id, np.asarray(Q, float).tobytes(), np.asarray(R, float).tobytes(), eps)
    if key not in _LQR:
        from scipy.linalg import solve_discrete_are
        env = gym.make(env_id).unwrapped
        env.reset(seed=0)
        nq = env.model.nq

        def f(x, u):
            env.set_state(x[:nq], x[nq:])
            env.do_simulation(np.array([u]), env.frame_skip)
            return np.concatenate([env.data.qpos, env.data.qvel]).copy()
        n = nq + env.model.nv
        x0 = np.zeros(n)
        A = np.stack([(f(x0 + eps * e, 0.0) - f(x0 - eps * e, 0.0)) / (2 * eps)
                      for e in np.eye(n)], axis=1)
        B = ((f(x0, eps) - f(x0, -eps)) / (2 * eps)).reshape(n, 1)
        Q, R = np.asarray(Q, float), np.asarray(R, float)
        P = solve_discrete_are(A, B, Q, R)
        _LQR[key] = (np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A).ravel(), P)
    return _LQR[key]


def inverted_pendulum_lqr():
    """InvertedPendulum-v5's :func:`mujoco_lqr` (Q = diag(1, 10, 1, 1), R = 1)."""
    return mujoco_lqr("InvertedPendulum-v5", np.diag([1.0, 10.0, 1.0, 1.0]), [[1.0]])


def inverted_pendulum_gain():
    return inverted_pendulum_lqr()[0]


def inverted_pendulum_expert(state, gain=1.0):
    return np.array([np.clip(-gain * inverted_pendulum_gain() @ state, -3.0, 3.0)])


EXPERTS = {"Pendulum-v1": pendulum_expert, "InvertedPendulum-v5": inverted_pendulum_expert}


def pendulum_demo_start(rng):
    return np.array([wrap_angle(np.pi + rng.uniform(-0.5, 0.5)), rng.uniform(-0.5, 0.5)])


def inverted_pendulum_demo_start(rng):
    return np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.15, 0.15),
                     rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])


DEMO_STARTS = {"Pendulum-v1": pendulum_demo_start,
               "InvertedPendulum-v5": inverted_pendulum_demo_start}

# -- crowds -----------------------------------------------------------------------------
# per task (noise max, delay max, gain spread, quitting probability): chosen so that
# 70-92 % of the demonstrations fail, as in the paper's crowd (43 of 50)
NOISY_FAULTS = {"Pendulum-v1": (0.4, 3, 0.5, 0.7), "InvertedPendulum-v5": (0.15, 1, 0.3, 0.5)}


def noisy_crowd(task, rng):
    expert, demo_start = EXPERTS[task.name], DEMO_STARTS[task.name]
    noise_max, delay_max, spread, quit_p = NOISY_FAULTS[task.name]
    out = []
    for i in range(10):
        gain = rng.uniform(1 - spread, 1 + spread)
        out.append((Mentor(f"noisy-{i}", lambda s, g=gain: expert(s, gain=g),
                           task.controls.high[0], noise=rng.uniform(0.02, noise_max),
                           delay=int(rng.integers(0, delay_max + 1)),
                           quit_after=int(rng.integers(task.max_steps // 4, task.max_steps))
                           if rng.random() < quit_p else None, rng=rng), demo_start))
    return out


def _pump(s, sign=1.0, target=5.0):
    th, thd = wrap_angle(s[0]), s[1]
    E = thd ** 2 / 6 + 5 * np.cos(th)
    return np.array([np.clip(2.0 * sign * (target - E) * np.sign(thd if thd else 1.0), -2, 2)])


def partial_pendulum(task, rng):
    out = []
    for i in range(4):  # pumpers: never balance
        wrong_top = i % 2 == 1

        def pumper(s, wrong_top=wrong_top):
            th, thd = wrap_angle(s[0]), s[1]
            if wrong_top and abs(th) < 0.6 and abs(thd) < 3:
                return np.array([np.clip(19.7 * th + 5.26 * thd, -2, 2)])  # pushes it over
            return _pump(s)
        out.append((Mentor(f"pumper-{i}", pumper, 2.0, noise=rng.uniform(0.05, 0.15),
                           rng=rng), pendulum_demo_start))
    for i in range(3):  # balancers: from near the top, for 1-4 s, then quit
        out.append((Mentor(f"balancer-{i}", pendulum_expert, 2.0,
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
        out.append((Mentor(f"wrong-{i}", wrong, 2.0, noise=rng.uniform(0.05, 0.15),
                           rng=rng), pendulum_demo_start))
    return out


def partial_inverted_pendulum(task, rng):
    """The rule of ``docs/gym-protocol.md``: 4 quitters (the expert, gain 0.7-1.3, who let
    go after 25-150 steps) and 6 one-sided mentors (3 per side: the expert while the
    pole leans to their side; on the other nothing, or for one of each three the wrong
    push); action noise 5-15 % of the force range."""
    expert = inverted_pendulum_expert
    out = []
    for i in range(4):
        gain = rng.uniform(0.7, 1.3)
        out.append((Mentor(f"quitter-{i}", lambda s, g=gain: expert(s, gain=g), 3.0,
                           noise=rng.uniform(0.05, 0.15),
                           quit_after=lambda r: int(r.integers(25, 151)), rng=rng),
                    inverted_pendulum_demo_start))
    for i in range(6):
        side = 1.0 if i < 3 else -1.0
        push_wrong = i % 3 == 2

        def one_sided(s, side=side, push_wrong=push_wrong):
            u = expert(s)
            if np.sign(s[1]) == side:
                return u
            return -u if push_wrong else np.zeros(1)
        out.append((Mentor(f"{'right' if side > 0 else 'left'}-{i}", one_sided, 3.0,
                           noise=rng.uniform(0.05, 0.15), rng=rng),
                    inverted_pendulum_demo_start))
    return out


def crowd_demonstrations(task, kind, seed=0, per_mentor=5):
    """The crowd's 50 demonstrations (10 mentors x ``per_mentor``), in the order
    mentors took turns."""
    rng = np.random.default_rng(seed)
    if kind == "noisy":
        mentors = noisy_crowd(task, rng)
    elif kind != "partial":
        raise ValueError(f"crowd must be 'noisy' or 'partial', got {kind!r}")
    elif task.name == "Pendulum-v1":
        mentors = partial_pendulum(task, rng)
    else:
        mentors = partial_inverted_pendulum(task, rng)
    return scripted_crowd(task, mentors, None, rng, per_mentor)


def inverted_pendulum_oracle(demo, segment_points):
    """The simulator's segment labels (``docs/gym-protocol.md``, the partial crowd's
    rule 3): a segment is right when V(x_last) <= V(x_first), V(x) = x'Px the
    cost-to-go of the simulator's linearisation."""
    P = inverted_pendulum_lqr()[1]
    b = segment_bounds(len(demo), segment_points)
    X = demo.states
    V = np.einsum("ni,ij,nj->n", X, P, X)
    return V[b[1:]] <= V[b[:-1]]


def builtin(env_id, crowd):
    """The built-in task description of ``env_id`` with its ``crowd``."""
    if env_id not in TASKS:
        raise ValueError(f"no built-in task {env_id!r} (built in: {', '.join(TASKS)}); "
                         "describe your own with --task module:function")
    task = TASKS[env_id]()
    oracle = inverted_pendulum_oracle if (env_id, crowd) == ("InvertedPendulum-v5",
                                                             "partial") else None
    return TaskDescription(task, crowd=lambda seed: crowd_demonstrations(task, crowd, seed),
                           starts=EVAL_STARTS[env_id], name=env_id, crowd_name=crowd,
                           segment_oracle=oracle)
