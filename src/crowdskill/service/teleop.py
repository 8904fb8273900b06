"""What the web teleoperation page drives: a task simulated on the server, one step per
frame. A session streams what the page draws (``frame()``), takes the mentor's command
(each axis -1..1 of a comfortable share of the limit) and records the episode as a
demonstration in the library's own state and control spaces."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration


class BlockSession:
    """The block (paper Fig. 2): push it to the green mark and stop there."""

    task = "block: reach and stop"
    axes = 1

    def __init__(self, rng):
        from ..envs.block import BlockEnv
        self.env = BlockEnv(dt=0.02, max_steps=1500)
        start, goal = rng.uniform(0.1, 0.9, 2)
        while abs(goal - start) < 0.3:
            goal = rng.uniform(0.1, 0.9)
        self.goal = float(goal)
        self.env.reset(options={"state": [start, 0.0], "goal": [goal, 0.0]})
        self.dt, self.max_steps = self.env.dt, self.env.max_steps

    def state(self):
        return self.env.state.copy()

    def frame(self):
        x = self.env.state
        return {"kind": "block", "x": float(x[0]), "v": float(x[1]), "goal": self.goal}

    def step(self, command):
        u = np.array([float(np.clip(command[0], -1, 1)) * self.env.max_force])
        _, _, term, trunc, info = self.env.step(u)
        return u, bool(term), bool(trunc), bool(info.get("success", False))

    def meta(self):
        return {"goal": self.goal}


class BottleSession:
    """The bottle puzzle: the mentor pushes and turns the L-shaped tool (world-frame
    wrench from the keys); the demonstration is kept in the tool frame the library uses."""

    task = "bottle"
    axes = 6
    share = 0.1  # of each limit per key: the tool is light and the limits are fast

    def __init__(self, rng):
        from ..envs.bottle import BottlePuzzleEnv
        from ..mentors.bottle import demo_start
        self.env = BottlePuzzleEnv(frame="tool")
        self.env.reset(options={"state": demo_start(rng)})
        self.dt, self.max_steps = self.env.dt, self.env.max_steps

    def state(self):
        return self.env.observe()

    def frame(self):
        from ..mentors.bottle import tool_axes
        s = self.env.get_state()
        foot, _, rod = tool_axes(s[3:6])
        r = lambda a: [round(float(v), 5) for v in a]
        return {"kind": "bottle", "corner": r(s[:3]), "rod": r(rod), "foot": r(foot),
                "ball": r(s[6:9])}

    def step(self, command):
        from ..envs.bottle import control_to_tool
        c = np.clip(np.asarray(command, np.float64)[:6], -1, 1)
        u = control_to_tool(c * self.share * self.env.controls.high, self.env.get_state()[5])
        _, _, term, trunc, info = self.env.step(u)
        return u, bool(term), bool(trunc), bool(info.get("success", False))

    def meta(self):
        return {}


def session_for(space, rng):
    """The teleoperation session of the registered task whose state space is this
    library's (:func:`crowdskill.tasks.for_space`), or None."""
    from ..tasks import for_space
    task = for_space(space)
    return None if task is None or task.teleop is None else task.teleop(rng)


def record(session, space, mentor, ts, xs, us, reached):
    """The episode as the mentor's demonstration (the last state with a zero control;
    states held to the library's box, which a mentor may overshoot)."""
    ts = list(ts) + [len(ts) * session.dt]
    X = np.clip(space.wrap(np.array(list(xs) + [session.state()])), space.low, space.high)
    us = list(us) + [np.zeros_like(us[0])]
    return Demonstration(np.array(ts), X, np.array(us), mentor=mentor,
                         task=session.task, source="human",
                         outcome="success" if reached else "failure",
                         meta={**session.meta(), "via": "web teleoperation"})
