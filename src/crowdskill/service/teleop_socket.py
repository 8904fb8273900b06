"""The teleoperation socket's protocol (``/v1/teleop/NAME``): the token first, one frame
out per control period (slowed by the mentor's time scale), the mentor's answer in, the
episode into the library as a demonstration, and what it taught back to the page. The
sessions it drives are :mod:`.teleop`'s. The API's own process serves it
(:mod:`.app`), and so does the teleoperation process (:mod:`.teleop_app`), which reaches
the library through the API."""
from __future__ import annotations

import asyncio
import json

import numpy as np
from fastapi import HTTPException
from starlette.websockets import WebSocketDisconnect

from .teleop import record, session_for


class Malformed(ValueError):
    """A WebSocket message the protocol does not allow."""


MAX_SESSIONS = 16   # simultaneous sessions a process runs (each simulates in a thread)


class Refused(Exception):
    """A session refused before its episode: the page is told ``message`` and the socket
    closes with ``code`` (4000 + the HTTP status it stands for)."""

    def __init__(self, message, code):
        super().__init__(message)
        self.message, self.code = message, code

    @classmethod
    def of(cls, e: HTTPException):
        """The refusal that stands for the API's answer ``e`` (401 -> 4401, ...)."""
        detail = e.detail if isinstance(e.detail, str) else json.dumps(e.detail)
        return cls(detail, 4000 + e.status_code)


async def serve_socket(ws, name, open_session, sessions, max_sessions=MAX_SESSIONS):
    """A teleoperation socket's life on library ``name``: accepted; the page's first
    message is ``{"token": ...}`` (not the URL: URLs land in access logs), with the
    start's ``seed`` if the mentor gave one;
    ``open_session(token, name)``, a coroutine, checks it and gives ``(who, handle)`` or
    raises :class:`Refused`; refused (4429) while ``max_sessions`` run
    (``sessions["active"]``, the app's sockets'); then one episode
    (:func:`run_session`)."""
    await ws.accept()

    async def refuse(message, code):
        await ws.send_json({"error": message})
        await ws.close(code=code)

    async def receive():
        try:
            msg = json.loads(await asyncio.wait_for(ws.receive_text(), timeout=10))
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError,  # KeyError: binary
                RecursionError):
            raise Malformed("messages must be JSON objects (text frames)") from None
        if not isinstance(msg, dict):
            raise Malformed("messages must be JSON objects")
        return msg

    try:
        first = await receive()
    except (Malformed, asyncio.TimeoutError, WebSocketDisconnect):
        return await refuse("send {\"token\": ...} first", 4401)
    try:
        seed = _seed(first)
        who, h = await open_session(str(first.get("token", "")).strip(), name)
    except Malformed as e:
        return await refuse(str(e), 4400)
    except Refused as e:
        return await refuse(e.message, e.code)
    # checked and counted with no await between: concurrent sockets cannot overrun it
    if sessions["active"] >= max_sessions:
        return await refuse(f"{max_sessions} teleoperation sessions run already; try later",
                            4429)
    sessions["active"] += 1
    try:
        await run_session(ws, h, name, who, receive, refuse, seed)
    finally:
        sessions["active"] -= 1


async def run_session(ws, h, name, who, receive, refuse, seed=None):
    """One teleoperation episode over the socket ``ws`` on library ``h`` (a
    :mod:`.libraries` handle), for mentor ``who`` (see the service's
    ``/v1/teleop/NAME``): frames out in real time (or slower: the message's
    ``time_scale``, simulated seconds per second, 0.1..1), commands in (``receive``), the
    episode into the library; ``refuse(message, code)`` answers and closes. ``h`` may
    be any handle with ``space``, ``upload``, ``status``, ``mine`` and ``routes_from``
    (:class:`.api_client.ApiLibrary` is one over HTTP). ``seed``: the start's draw (the
    same seed, the same start: a study's mentors all begin alike), else a fresh one."""
    space = h.space  # fixed for a library's life: no need to queue behind writes
    sess = await asyncio.to_thread(session_for, space, np.random.default_rng(seed))
    if sess is None:
        return await refuse(f"no teleoperation for library {name!r}: no registered "
                            "task with teleoperation has its states", 4422)
    ts, xs, us = [], [], []
    reached = paused = False
    loop = asyncio.get_running_loop()
    t0 = due = loop.time()
    scale = 1.0  # the mentor's slow motion
    tick = 0  # frames sent; k: steps simulated (a pause sends frames without steps)
    try:
        # a session ends at the episode's time limit, or (paused, undone, slowed down)
        # after four times its length in real time: a page does not hold a session for good
        while len(ts) < sess.max_steps and loop.time() - t0 < 4 * sess.max_steps * sess.dt:
            await asyncio.sleep(max(0.0, due - loop.time()))
            tick += 1
            k, x = len(ts), sess.state()
            # the first frame carries what the page builds its view from, if anything
            scene = sess.scene() if tick == 1 else None
            await ws.send_json({"t": k * sess.dt, **sess.frame(),
                                **({"scene": scene} if scene else {}),
                                **({"paused": True} if paused else {})})
            msg = await receive()
            scale = _time_scale(msg, scale)
            # the next frame one period on; after a stall (a slow machine) at most one
            # frame is caught up, not a burst of them: the mentor would see a jump
            due = max(due, loop.time() - sess.dt / scale) + sess.dt / scale
            if "undo" in msg:  # back by this many seconds: the episode is cut there
                cut = await asyncio.to_thread(sess.rewind, _seconds(msg["undo"]) / sess.dt)
                del ts[cut:], xs[cut:], us[cut:]
                continue
            paused = bool(msg.get("pause", False))
            if paused:  # the simulation holds still; frames go on, nothing is recorded
                continue
            cmd = _command(msg, sess.axes)
            target = _target(msg, sess.target_axes)
            u, term, trunc, success = await asyncio.to_thread(sess.step, cmd, target)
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
    except HTTPException as e:  # the writer's queue full (503), the API's refusal
        no = Refused.of(e)
        return await refuse(f"{no.message}: this episode was not stored", no.code)
    try:
        taught = await _taught(h, r, who, xs[0], sess.goal_request())
    except HTTPException:  # stored all the same: the page is told so, without the rest
        taught = {"new_cells": r.get("new_cells"), "total_new_cells": None,
                  "routes_from_start": None}
    try:
        await ws.send_json({"done": True, "demo_id": r["id"], **taught,
                            "queued": taught["new_cells"] is None,
                            "frames_per_s": hz, "outcome": "success" if reached else "failure"})
        await ws.close()
    except (WebSocketDisconnect, RuntimeError):
        pass


async def _taught(h, r, who, start, goal):
    """What the episode (its upload's answer ``r``) taught: its new cells (once built),
    the mentor's new cells in all, and whether the library now routes from where it
    began (None while the demonstration waits for the library's builder)."""
    new = r.get("new_cells")
    for _ in range(30 if new is None else 0):  # queued: give the builder a moment
        s = await asyncio.to_thread(h.status, r["id"])
        if s["built"]:
            new = s["new_cells"]
            break
        await asyncio.sleep(0.1)
    rows = await asyncio.to_thread(h.mine, who[0])
    routes = None if new is None else await asyncio.to_thread(h.routes_from, start, goal)
    return {"new_cells": new, "total_new_cells": sum(d["new_cells"] for d in rows),
            "routes_from_start": routes}


# a mentor's speed scale: down to a tenth of the keys' usual speed, for fine work
SPEEDS = (0.1, 1.0)
# slow motion: down to a tenth of real time
TIME_SCALES = (0.1, 1.0)


def _seed(first):
    """The first message's ``seed`` (a whole number, 0 or more), or None."""
    v = first.get("seed")
    if v is None:
        return None
    whole = (isinstance(v, int) and not isinstance(v, bool)) or (
        isinstance(v, float) and v.is_integer())  # not inf, not NaN
    if not whole or not 0 <= v < 2 ** 63:
        raise Malformed("seed: a whole number from 0 (the same number, the same start)")
    return int(v)


def _seconds(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise Malformed("undo: a number of seconds") from None
    if not np.isfinite(v) or v < 0:
        raise Malformed("undo: a number of seconds, 0 or more")
    return v


def _time_scale(msg, now):
    """The message's slow motion (simulated seconds per second), else the one in use."""
    if "time_scale" not in msg:
        return now
    try:
        v = float(msg["time_scale"])
    except (TypeError, ValueError):
        raise Malformed("time_scale: a number, 0.1..1") from None
    if not np.isfinite(v):
        raise Malformed("time_scale: a number, 0.1..1")
    return float(np.clip(v, *TIME_SCALES))


def _target(msg, axes):
    """The pose the handle is put at (a pointer drag, a headset's controller), or None."""
    t = msg.get("target")
    if t is None:
        return None
    if not axes:
        raise Malformed("target: this task has no handle to put anywhere")
    try:
        t = [float(v) for v in t] if isinstance(t, list) else None
    except (TypeError, ValueError):
        t = None
    if t is None or len(t) != axes or not all(np.isfinite(t)):
        raise Malformed(f"target: a list of {axes} finite numbers (the handle's pose)")
    return t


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
