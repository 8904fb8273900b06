"""What the web teleoperation page drives: a task simulated on the server, one step per
frame. A session streams what the page draws (``frame()``), takes the mentor's command
(each axis -1..1; what an axis moves is the task's: the block's force, the bottle's
handle) and records the episode as a demonstration in the library's own state and
control spaces."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration


class Session:
    """What the sessions share: ``step(command, target)`` for the page's command (each
    axis -1..1) and, where the task has a handle (``target_axes`` numbers: a pointer
    drag's or a headset controller's pose), the pose it is put at; and
    ``rewind(frames)``, the mentor's undo, which replays the episode's commands from its
    start up to the cut (the simulation is deterministic, so nothing of the simulator's
    own state is copied or reached into)."""

    target_axes = 0

    def _begin(self, options, seed):
        # the same seed again on a rewind: what the reset draws (the block's friction)
        # is drawn again alike
        self._options, self._seed, self._commands = options, seed, []
        self.env.reset(seed=seed, options=options)
        self.dt, self.max_steps = self.env.dt, self.env.max_steps

    def step(self, command, target=None):
        out = self._step(command, target)
        self._commands.append((list(command), target))
        return out

    def rewind(self, frames):
        """Undo the last ``frames`` steps; returns how many steps remain."""
        keep = self._commands[:max(0, len(self._commands) - int(round(frames)))]
        self._begin(self._options, self._seed)
        for c, target in keep:
            self.step(c, target)
        return len(keep)


class BlockSession(Session):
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
        self._begin({"state": [start, 0.0], "goal": [goal, 0.0]}, int(rng.integers(2 ** 31)))

    def state(self):
        return self.env.state.copy()

    def scene(self):
        """Nothing to build: the page draws the block on its own."""
        return None

    def frame(self):
        x = self.env.state
        return {"kind": "block", "x": float(x[0]), "v": float(x[1]), "goal": self.goal}

    def _step(self, command, target=None):
        u = np.array([float(np.clip(command[0], -1, 1)) * self.env.max_force])
        _, _, term, trunc, info = self.env.step(u)
        return u, bool(term), bool(trunc), bool(info.get("success", False))

    def meta(self):
        return {"goal": self.goal}

    def goal_request(self):
        """Where the library should route this episode's start to, as a route request
        names it: the mark, at rest (within the env's success tolerance)."""
        (x, v), (tx, tv) = self.env.state_space().names, self.env.goal_tolerance
        return {"region": {x: [self.goal - tx, self.goal + tx], v: [-tv, tv]}}


class BottleSession(Session):
    """The bottle puzzle. The mentor moves a handle (the tool's pose the mentor wants, in
    the world frame): a key or a stick gives its velocity (each axis -1..1 of ``RATE``), a
    pointer drag or a headset's controller its pose; the tool follows the handle on a
    spring, the stiffness the scripted mentors hold it by (:data:`..mentors.bottle.KP`),
    within the motors' limits. A wrench straight from the keys, which this page first
    had, jolts the 50 g tool: a key is on or off, and on is far too much or too little.
    A pose (a drag, a hand) is not jumped to: the handle goes there at ``REACH`` times a
    key's speed at most, so that a flick of the wrist is no full-force blow either; a key
    pressed meanwhile takes over. The demonstration keeps the wrench applied, in the
    tool frame the library uses, within its limits there (as the scripted mentors')."""

    task = "bottle"
    axes = 6
    target_axes = 6
    # a full key's handle speed (m/s, rad/s): in x and y a third of the scripted expert's
    # set point's, slow enough that a tap places the foot within a millimetre; in z
    # enough to go in and out of the bottle in a few seconds
    RATE = np.array([0.05, 0.05, 0.1, 0.5, 0.5, 1.0])
    REACH = 4.0

    def __init__(self, rng):
        from ..envs.bottle import BottlePuzzleEnv, state_space
        from ..mentors.bottle import demo_start
        self.env = BottlePuzzleEnv(frame="tool")
        box = state_space("world")
        self._box = box.low[:6], box.high[:6]
        self._scene = None  # the geometry the page was sent (scene()): its bodies' poses
        self._begin({"state": demo_start(rng)}, int(rng.integers(2 ** 31)))

    def _begin(self, options, seed):
        super()._begin(options, seed)
        self.handle = self.env.get_state()[:6].copy()
        self._goal = None  # the pose the handle is on its way to, if any

    def state(self):
        return self.env.observe()

    def scene(self):
        """The simulation's own geometry for the page's 3-D view (sent once), and the
        goal: the ball's height above the neck (:func:`~crowdskill.envs.bottle.goal_region`)."""
        from ..envs import mujoco_scene
        from ..envs.bottle import goal_region
        self._scene = mujoco_scene.scene(self.env.model)
        lo, hi = goal_region("world").bounds["ball_z"]
        return {**self._scene, "goal": {"ball_z": [float(lo), float(min(hi, 1.0))]}}

    def goal_request(self):
        """The task's goal (the ball above the neck; its predicate cannot travel in a
        request, so the request names it)."""
        return "task"

    def frame(self):
        """What the page draws: the tool's corner and axes, the ball and the handle (the
        pose the tool is pulled to); the bodies' poses once the scene was sent."""
        from ..envs import mujoco_scene
        from ..mentors.bottle import tool_axes
        s = self.env.get_state()
        foot, _, rod = tool_axes(s[3:6])
        r = lambda a: [round(float(v), 5) for v in a]
        out = {"kind": "bottle", "corner": r(s[:3]), "rod": r(rod), "foot": r(foot),
               "ball": r(s[6:9]), "handle": r(self.handle)}
        if self._scene:
            out["poses"] = mujoco_scene.poses(self.env.model, self.env.data,
                                              self._scene["bodies"])
        return out

    def _step(self, command, target=None):
        from ..envs.bottle import control_to_tool
        from ..mentors.bottle import KP
        from ..space import wrap_angle
        lo, hi = self._box
        keys = np.clip(np.asarray(command, np.float64)[:6], -1, 1)
        if target is not None:
            self._goal = np.clip(np.asarray(target, np.float64), lo, hi)
        if keys.any():
            self._goal = None
        h = self.handle.copy()
        if self._goal is not None:
            to = self._goal - h
            to[5] = wrap_angle(to[5])
            reach = self.REACH * self.RATE * self.dt
            h += np.clip(to, -reach, reach)
        h += keys * self.RATE * self.dt
        h[5] = wrap_angle(h[5])
        self.handle = np.clip(h, lo, hi)
        s = self.env.get_state()
        err = self.handle - s[:6]
        err[5] = wrap_angle(err[5])
        c = self.env.controls
        u = np.clip(control_to_tool(KP * err, s[5]), c.low, c.high)
        _, _, term, trunc, info = self.env.step(u)
        return u, bool(term), bool(trunc), bool(info.get("success", False))

    def meta(self):
        return {}


def session_for(space, rng):
    """The teleoperation session of the registered task whose state space is this
    library's (:func:`crowdskill.tasks.for_space`; its ``teleop`` names the class), or
    None."""
    import importlib
    from ..tasks import for_space
    task = for_space(space)
    if task is None or task.teleop is None:
        return None
    module, _, name = task.teleop.partition(":")
    return getattr(importlib.import_module(module), name)(rng)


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
