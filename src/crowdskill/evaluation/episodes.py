"""The policy protocol and the one episode runner.

A *policy* has ``reset(start)`` (called at the start of every episode with the first
state it will see) and ``__call__(state, t) -> control``; it may expose ``decision`` (with ``mode``
and, for a fallback, ``reason``), which the runner counts step by step. Policies without
it count as mode ``"direct"``.

A *task* says how to run an episode of its environment:
``make_env()``, ``reset(env, start, seed) -> state``,
``step(env, u) -> (state, reward, terminated, truncated, info)``,
``success(states, terminated, truncated, info) -> bool``, ``dt(env)`` and ``max_steps``.
A task whose goal changes per episode also has ``episode_goal(env)``; a policy that
takes a new goal (``set_goal(goal)``) is given it after each reset.
Terminated means a terminal state (reached or lost), truncated a time limit; which
end it was is the task's ``success``, never ``terminated`` itself.

Every episode ends for one :data:`TERMINAL_REASONS`: "solved"; "lost" (a terminal
state that is not success: the bottle's ball out of the scene, a pendulum fallen);
"stalled" (the time ran out with the state still: for the last ``STALL_SECONDS`` it
stayed within ``STALL_RADIUS`` of where it ended, in normalised units); "timeout"
(the time ran out while it still moved).
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

TERMINAL_REASONS = ("solved", "lost", "stalled", "timeout")
STALL_SECONDS = 2.0   # of the episode's end
STALL_RADIUS = 0.02   # normalised: 2 % of each dimension's range

@dataclass
class Episode:
    """One episode: ``states`` (T, D) seen before each control, ``controls`` (T, C)."""
    success: bool
    steps: int
    seconds: float
    policy_seconds: float
    ret: float
    terminated: bool
    truncated: bool
    modes: Counter = field(default_factory=Counter)
    reasons: Counter = field(default_factory=Counter)
    states: np.ndarray | None = None
    controls: np.ndarray | None = None
    frames: list = field(default_factory=list)
    reason: str = ""


def terminal_reason(success, terminated, states, space, dt):
    """Why an episode ended (:data:`TERMINAL_REASONS`), from its success, whether it
    terminated and its states (T, D)."""
    if success:
        return "solved"
    if terminated:
        return "lost"
    n = max(1, int(round(STALL_SECONDS / dt)))
    if len(states) >= n:
        Z = space.encode(np.asarray(states[-n:], np.float64))
        if np.sqrt(((Z - Z[-1]) ** 2).sum(1)).max() <= STALL_RADIUS:
            return "stalled"
    return "timeout"


def _mode(policy):
    d = getattr(policy, "decision", None)
    if d is None:
        return "direct", None
    mode = getattr(d, "mode", "direct")
    return mode, (getattr(d, "reason", None) if mode == "fallback" else None)


def run_episode(task, env, policy, start, seed=None, record_every=0, render=None):
    """Run ``policy`` from ``start`` until the task terminates or ``task.max_steps``.
    ``record_every`` > 0 keeps a frame (``render()``) every that many steps."""
    state = task.reset(env, start, seed)
    goal_of = getattr(task, "episode_goal", None)
    if goal_of is not None and hasattr(policy, "set_goal"):
        policy.set_goal(goal_of(env))
    policy.reset(state)
    dt = task.dt(env)
    low, high = task.controls.low, task.controls.high
    states, controls, frames = [], [], []
    modes, reasons = Counter(), Counter()
    spent, ret = 0.0, 0.0
    term = trunc = False
    info = {}
    for k in range(task.max_steps):
        states.append(state)
        t0 = time.perf_counter()
        u = np.clip(np.asarray(policy(state, k * dt), np.float64), low, high)
        spent += time.perf_counter() - t0
        m, why = _mode(policy)
        modes[m] += 1
        if why:
            reasons[why] += 1
        controls.append(u)
        if record_every and k % record_every == 0 and render is not None:
            frames.append(render())
        state, r, term, trunc, info = task.step(env, u)
        ret += float(r)
        if term or trunc:
            break
    S, U = np.array(states), np.array(controls)
    ok = bool(task.success(S, term, trunc, info))
    why = terminal_reason(ok, term, S, task.space, dt)
    return Episode(ok, len(S), len(S) * dt, spent, ret, bool(term), bool(trunc), modes,
                   reasons, S, U, frames, why)


@dataclass
class EpisodeSummary:
    """A method's episodes on one set of starts."""
    successes: int
    starts: int
    solved: list
    mean_return: float
    time_to_solve_s: float | None
    control_hz: float
    modes: dict
    fallback_reasons: dict
    terminal_reasons: dict = field(default_factory=dict)

    def to_dict(self):
        return dict(self.__dict__)


def summarise(episodes):
    ok = [e for e in episodes if e.success]
    modes, reasons = Counter(), Counter()
    for e in episodes:
        modes.update(e.modes)
        reasons.update(e.reasons)
    steps = sum(e.steps for e in episodes)
    return EpisodeSummary(
        successes=len(ok), starts=len(episodes), solved=[bool(e.success) for e in episodes],
        mean_return=float(np.mean([e.ret for e in episodes])) if episodes else float("nan"),
        time_to_solve_s=float(np.mean([e.seconds for e in ok])) if ok else None,
        control_hz=float(steps / max(sum(e.policy_seconds for e in episodes), 1e-9)),
        modes=dict(modes), fallback_reasons=dict(reasons),
        terminal_reasons={k: sum(e.reason == k for e in episodes) for k in TERMINAL_REASONS})


def evaluate(task, policies, starts, seed=0, bar=None, env=None, keep=False):
    """Every policy of ``{name: policy}`` from every start (episode i gets seed
    ``seed + i``). Returns ``{name: EpisodeSummary}`` (and the episodes with ``keep``).
    With a parallel runner in use (:func:`.parallel.use`), the same episodes run there."""
    from .parallel import current
    if current() is not None:
        return current().evaluate(task, policies, starts, seed=seed, bar=bar, keep=keep)
    env = env if env is not None else task.make_env()
    out, kept = {}, {}
    for name, policy in policies.items():
        eps = []
        for i, s in enumerate(starts):
            eps.append(run_episode(task, env, policy, s, seed + i))
            if not keep:
                eps[-1].states = eps[-1].controls = None
            if bar is not None:
                bar.set_postfix(**{name: f"{sum(e.success for e in eps)}/{len(eps)} solved"})
                bar.update(1)
        out[name] = summarise(eps)
        kept[name] = eps
    return (out, kept) if keep else out
