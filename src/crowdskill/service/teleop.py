"""What the web teleoperation page drives: a task simulated on the server, one step per
frame. A session streams what the page draws (``frame()``), takes the mentor's command
(each axis -1..1 of a comfortable share of the limit) and records the episode as a
demonstration in the library's own state and control spaces."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration


class Session:
    """What the sessions share: ``step(command)`` for the page's command (each axis
    -1..1), and ``rewind(frames)``, the mentor's undo, which replays the episode's
    commands from its start up to the cut (the simulation is deterministic, so nothing
    of the simulator's own state is copied or reached into)."""

    def _begin(self, options, seed):
        # the same seed again on a rewind: what the reset draws (the block's friction)
        # is drawn again alike
        self._options, self._seed, self._commands = options, seed, []
        self.env.reset(seed=seed, options=options)
        self.dt, self.max_steps = self.env.dt, self.env.max_steps

    def step(self, command):
        out = self._step(command)
        self._commands.append(list(command))
        return out

    def rewind(self, frames):
        """Undo the last ``frames`` steps; returns how many steps remain."""
        keep = self._commands[:max(0, len(self._commands) - int(round(frames)))]
        self._begin(self._options, self._seed)
        for c in keep:
            self.step(c)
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

    def _step(self, command):
        u = np.array([float(np.clip(command[0], -1, 1)) * self.env.max_force])
        _, _, term, trunc, info = self.env.step(u)
        return u, bool(term), bool(trunc), bool(info.get("success", False))

    def meta(self):
        return {"goal": self.goal}

    def goal_state(self, space):
        """Where the library should route this episode's start to: the mark, at rest
        (within the env's success tolerance)."""
        from ..goals import Region
        (x, v), (tx, tv) = space.names[:2], self.env.goal_tolerance
        return Region(space, {x: (self.goal - tx, self.goal + tx), v: (-tv, tv)})


class BottleSession(Session):
    """The bottle puzzle: the mentor pushes and turns the L-shaped tool (world-frame
    wrench from the keys); the demonstration is kept in the tool frame the library uses."""

    task = "bottle"
    axes = 6
    share = 0.1  # of each limit per key: the tool is light and the limits are fast

    def __init__(self, rng):
        from ..envs.bottle import BottlePuzzleEnv
        from ..mentors.bottle import demo_start
        self.env = BottlePuzzleEnv(frame="tool")
        self._scene = None  # the geometry the page was sent (scene()): its bodies' poses
        self._begin({"state": demo_start(rng)}, int(rng.integers(2 ** 31)))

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

    def goal_state(self, space):
        """The task's goal region in the library's states (the ball above the neck)."""
        from ..tasks import for_space
        return for_space(space).goal()

    def frame(self):
        from ..envs import mujoco_scene
        from ..mentors.bottle import tool_axes
        s = self.env.get_state()
        foot, _, rod = tool_axes(s[3:6])
        r = lambda a: [round(float(v), 5) for v in a]
        out = {"kind": "bottle", "corner": r(s[:3]), "rod": r(rod), "foot": r(foot),
               "ball": r(s[6:9])}
        if self._scene:
            out["poses"] = mujoco_scene.poses(self.env.model, self.env.data,
                                              self._scene["bodies"])
        return out

    def _step(self, command):
        from ..envs.bottle import control_to_tool
        c = np.clip(np.asarray(command, np.float64)[:6], -1, 1)
        u = control_to_tool(c * self.share * self.env.controls.high, self.env.get_state()[5])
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


class Malformed(ValueError):
    """A WebSocket message the protocol does not allow."""


async def run_session(ws, h, name, who, receive, refuse):
    """One teleoperation episode over the socket ``ws`` on library ``h`` (a
    :mod:`.libraries` handle), for
    mentor ``who`` (see the service's ``/v1/teleop/NAME``): frames out in real time,
    commands in (``receive``), the episode into the library; ``refuse(message, code)``
    answers and closes."""
    import asyncio

    from starlette.websockets import WebSocketDisconnect

    from .writer import Busy
    space = h.space  # fixed for a library's life: no need to queue behind writes
    sess = await asyncio.to_thread(session_for, space, np.random.default_rng())
    if sess is None:
        return await refuse(f"no teleoperation for library {name!r}: no registered "
                            "task with teleoperation has its states", 4422)
    ts, xs, us = [], [], []
    reached = paused = False
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    tick = 0  # frames sent; k: steps simulated (a pause sends frames without steps)
    try:
        # a session ends at the episode's time limit, or (paused, undone) after frames
        # worth four times it: a paused page does not hold a session for good
        while len(ts) < sess.max_steps and tick < 4 * sess.max_steps:
            await asyncio.sleep(max(0.0, t0 + tick * sess.dt - loop.time()))
            tick += 1
            k, x = len(ts), sess.state()
            # the first frame carries what the page builds its view from, if anything
            scene = sess.scene() if tick == 1 else None
            await ws.send_json({"t": k * sess.dt, **sess.frame(),
                                **({"scene": scene} if scene else {}),
                                **({"paused": True} if paused else {})})
            msg = await receive()
            if "undo" in msg:  # back by this many seconds: the episode is cut there
                cut = await asyncio.to_thread(sess.rewind, _seconds(msg["undo"]) / sess.dt)
                del ts[cut:], xs[cut:], us[cut:]
                continue
            paused = bool(msg.get("pause", False))
            if paused:  # the simulation holds still; frames go on, nothing is recorded
                continue
            cmd = _command(msg, sess.axes)
            u, term, trunc, success = await asyncio.to_thread(sess.step, cmd)
            ts.append(k * sess.dt)
            xs.append(x)
            us.append(u)
            if term:  # a terminal state: reached, or lost (info["success"] says which)
                reached = success
                break
            if trunc or msg.get("stop"):
                break
    except Malformed as e:
        return await refuse(str(e), 4400)
    except (WebSocketDisconnect, asyncio.TimeoutError):
        pass
    if len(ts) < 2:
        return
    hz = tick / max(loop.time() - t0, 1e-9)
    demo = record(sess, space, who[0], ts, xs, us, reached)
    try:
        r = await h.upload(demo, None)
    except Busy as e:
        return await refuse(f"{e.detail}: this episode was not stored", 4503)
    new = r.get("new_cells")
    for _ in range(30 if new is None else 0):  # queued: give the builder a moment
        s = await asyncio.to_thread(h.status, r["id"])
        if s["built"]:
            new = s["new_cells"]
            break
        await asyncio.sleep(0.1)
    rows = await asyncio.to_thread(h.mine, who[0])
    total = sum(d["new_cells"] for d in rows)
    # what the mentor taught: does the library now route from where this episode began?
    # (None while the demonstration waits for the library's builder)
    routes = None if new is None else await asyncio.to_thread(
        h.read, lambda lib: _routes(lib, xs[0], sess.goal_state(space)))
    try:
        await ws.send_json({"done": True, "demo_id": r["id"], "new_cells": new,
                            "queued": new is None, "total_new_cells": total,
                            "routes_from_start": routes,
                            "frames_per_s": hz, "outcome": "success" if reached else "failure"})
        await ws.close()
    except (WebSocketDisconnect, RuntimeError):
        pass


def _routes(lib, start, goal):
    from ..routing import NoRoute
    try:
        lib.route(np.asarray(start, np.float64), goal)
        return True
    except NoRoute:
        return False


# a mentor's speed scale: down to a tenth of the keys' usual share, for fine work
SPEEDS = (0.1, 1.0)


def _seconds(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise Malformed("undo: a number of seconds") from None
    if not np.isfinite(v) or v < 0:
        raise Malformed("undo: a number of seconds, 0 or more")
    return v


def _command(msg, axes):
    """The page's command (``axes`` numbers, -1..1 each), scaled by its ``speed``."""
    cmd = msg.get("command", [msg.get("force", 0.0)])
    try:
        cmd = [float(c) for c in (cmd if isinstance(cmd, list) else [cmd])]
        speed = float(msg.get("speed", 1.0))
    except (TypeError, ValueError):
        raise Malformed("command: a list of numbers (speed: a number)") from None
    cmd = cmd[:axes] + [0.0] * max(0, axes - len(cmd))
    if not all(np.isfinite(cmd)) or not np.isfinite(speed):
        raise Malformed("command: numbers must be finite")
    speed = float(np.clip(speed, *SPEEDS))
    return [c * speed for c in cmd]
