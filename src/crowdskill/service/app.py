"""The HTTP API (FastAPI). One process serves the libraries under a data folder; writes
to each library go through one writer thread, so concurrent uploads never interleave a
half-added demonstration, and an upload is answered 2xx only once committed."""
from __future__ import annotations

import json
import queue
import threading
from concurrent.futures import Future
from pathlib import Path

import numpy as np
from fastapi import Depends, FastAPI, Header, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse
from starlette.websockets import WebSocketDisconnect

from ..demonstrations import Demonstration, DemonstrationError
from ..demonstrations.formats import read_parquet
from ..goals import Region
from ..library import KnowledgeLibrary
from ..routing import NoRoute
from ..space import StateSpace
from .auth import RateLimiter, Tokens

MAX_BODY = 8 * 2 ** 20
MAX_POINTS = 20_000
RATE_PER_MINUTE = 600
PARQUET_TYPES = ("application/vnd.apache.parquet", "application/x-parquet")


def rejected(e: DemonstrationError):
    """A demonstration that fails validation: 422 naming the field and row."""
    return HTTPException(422, {"field": e.field, "row": e.row, "message": str(e)})


class Writer:
    """The one thread that writes to a library; ``submit(fn)`` returns a Future."""

    def __init__(self, lib):
        self.lib = lib
        self.q = queue.Queue()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self):
        while True:
            fn, fut = self.q.get()
            try:
                fut.set_result(fn(self.lib))
            except BaseException as e:  # delivered to the waiting request
                fut.set_exception(e)

    def submit(self, fn):
        fut = Future()
        self.q.put((fn, fut))
        return fut


class Libraries:
    def __init__(self, root):
        self.root = Path(root)
        (self.root / "libraries").mkdir(parents=True, exist_ok=True)
        self.open = {}
        self.lock = threading.Lock()

    def path(self, name):
        if not name.replace("-", "").replace("_", "").isalnum() or len(name) > 64:
            raise HTTPException(400, f"library name {name!r}: letters, digits, - and _ only")
        return self.root / "libraries" / f"{name}.sqlite"

    def get(self, name):
        with self.lock:
            if name not in self.open:
                p = self.path(name)
                if not p.exists():
                    raise HTTPException(404, f"no library {name!r}")
                self.open[name] = Writer(KnowledgeLibrary.open(p))
            return self.open[name]

    def create(self, name, params):
        p = self.path(name)
        with self.lock:
            if p.exists():
                raise HTTPException(409, f"library {name!r} exists")
            lib = KnowledgeLibrary(path=p, **params)
            self.open[name] = Writer(lib)
            return lib


def create_app(data_dir, rate_per_minute=RATE_PER_MINUTE, max_body=MAX_BODY,
               max_points=MAX_POINTS):
    data = Path(data_dir)
    data.mkdir(parents=True, exist_ok=True)
    tokens = Tokens(data / "auth.sqlite")
    libs = Libraries(data)
    limiter = RateLimiter(rate_per_minute)
    app = FastAPI(title="crowdskill", version="1",
                  description="Demonstration upload and skill synthesis for a crowd of mentors.")
    app.state.tokens, app.state.libraries = tokens, libs

    @app.middleware("http")
    async def body_limit(request: Request, call_next):
        n = request.headers.get("content-length")
        if n is not None and n.isdigit() and int(n) > max_body:
            return JSONResponse({"detail": f"body of {n} bytes exceeds {max_body}"}, 413)
        return await call_next(request)

    def mentor(authorization: str | None = Header(default=None)):
        token = (authorization or "").removeprefix("Bearer ").strip()
        who = tokens.lookup(token)
        if who is None:
            raise HTTPException(401, "missing or unknown API token (Authorization: Bearer ...)")
        if not limiter.allow(token):
            raise HTTPException(429, f"more than {rate_per_minute} requests per minute")
        return who

    def admin(who=Depends(mentor)):
        if not who[1]:
            raise HTTPException(403, "this needs an admin token")
        return who

    async def raw_body(request: Request):
        raw = await request.body()
        if len(raw) > max_body:
            raise HTTPException(413, f"body exceeds {max_body} bytes")
        return raw

    async def json_body(request: Request):
        raw = await raw_body(request)
        try:
            return json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise HTTPException(400, f"body is not JSON: {e}") from None

    @app.post("/v1/libraries", status_code=201)
    async def create_library(request: Request, who=Depends(admin)):
        body = await json_body(request)
        try:
            params = {"space": StateSpace.from_dict(body["space"]),
                      "controls": StateSpace.from_dict(body["controls"]),
                      **{k: body[k] for k in ("cell_size", "segment_points",
                                              "max_segments_per_edge") if k in body}}
            name = body["name"]
        except (KeyError, TypeError, ValueError) as e:
            raise HTTPException(422, f"library definition: {e}") from None
        libs.create(name, params)
        return {"name": name}

    async def parquet_demo(request: Request, who):
        """A long demonstration as one LeRobot-style Parquet episode (the format of
        ``crowdskill.demonstrations.write_parquet``)."""
        import io

        raw = await raw_body(request)
        try:
            demos = read_parquet(io.BytesIO(raw))
        except DemonstrationError:
            raise
        except Exception as e:  # pyarrow's errors for bytes that are not Parquet
            raise HTTPException(400, f"body is not Parquet: {e}") from None
        if len(demos) != 1:
            raise HTTPException(422, f"episode_index: one demonstration per upload, got {len(demos)}")
        demo = demos[0]
        if demo.mentor not in ("anonymous", who[0]):
            raise HTTPException(403, f"mentor: this token belongs to {who[0]!r}")
        demo.mentor = who[0]
        return demo

    async def json_demo(request: Request, who):
        body = await json_body(request)
        if not isinstance(body, dict):
            raise HTTPException(422, "demonstration: must be a JSON object")
        if body.get("mentor", who[0]) != who[0]:
            raise HTTPException(403, f"mentor: this token belongs to {who[0]!r}")
        body["mentor"] = who[0]
        return Demonstration.from_dict(body)

    @app.post("/v1/demonstrations", status_code=201)
    async def upload(request: Request, library: str, who=Depends(mentor),
                     idempotency_key: str | None = Header(default=None)):
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        try:
            demo = await (parquet_demo if ctype in PARQUET_TYPES else json_demo)(request, who)
        except DemonstrationError as e:
            raise rejected(e) from None
        except TypeError as e:
            raise HTTPException(422, f"demonstration: {e}") from None
        if len(demo) > max_points:
            raise HTTPException(413, f"t: {len(demo)} points exceed the limit of {max_points}")
        w = libs.get(library)
        key = None if idempotency_key is None else f"{who[0]}:{idempotency_key}"[:200]
        fut = w.submit(lambda lib: lib.add(demo, idempotency_key=key))
        try:
            import asyncio
            r = await asyncio.wrap_future(fut)
        except DemonstrationError as e:
            raise rejected(e) from None
        return {"id": r.demo_id, "new_cells": r.new_cells, "segments": r.segments,
                "duplicate": r.duplicate}

    @app.get("/v1/libraries/{name}")
    async def stats(name: str, who=Depends(mentor)):
        import asyncio
        s = await asyncio.wrap_future(libs.get(name).submit(lambda lib: lib.stats()))
        return s

    @app.get("/v1/libraries/{name}/demonstrations")
    async def mine(name: str, who=Depends(mentor)):
        import asyncio
        rows = await asyncio.wrap_future(
            libs.get(name).submit(lambda lib: lib.demonstrations(mentor=who[0])))
        return {"mentor": who[0], "demonstrations": rows,
                "new_cells": sum(r["new_cells"] for r in rows)}

    @app.delete("/v1/libraries/{name}/demonstrations/{demo_id}")
    async def delete(name: str, demo_id: int, who=Depends(mentor)):
        import asyncio

        def run(lib):
            own = {r["id"] for r in lib.demonstrations(mentor=who[0])}
            if demo_id not in own:
                raise HTTPException(404, f"no demonstration {demo_id} of {who[0]!r}")
            lib.delete_demonstration(demo_id)
        await asyncio.wrap_future(libs.get(name).submit(run))
        return {"deleted": demo_id}

    @app.post("/v1/libraries/{name}/route")
    async def route(name: str, request: Request, who=Depends(mentor)):
        body = await json_body(request)
        import asyncio

        def run(lib):
            try:
                start = np.asarray(body["start"], np.float64)
                g = body["goal"]
                goal = Region(lib.space, g["region"]) if isinstance(g, dict) else np.asarray(g, np.float64)
                via = [np.asarray(v, np.float64) for v in body.get("via", [])]
                return lib.route(start, goal, via).to_dict()
            except NoRoute as e:
                raise HTTPException(404, {"leg": e.leg, "message": str(e)}) from None
            except (KeyError, TypeError, ValueError) as e:
                raise HTTPException(422, f"route request: {e}") from None
        return await asyncio.wrap_future(libs.get(name).submit(run))

    @app.get("/teleop", response_class=HTMLResponse, include_in_schema=False)
    async def teleop_page():
        return (Path(__file__).with_name("static") / "teleop.html").read_text()

    @app.websocket("/v1/teleop/{name}")
    async def teleop(ws: WebSocket, name: str, token: str = ""):
        """The library's task (the registered task with its state space,
        :mod:`crowdskill.tasks`) simulated here, one frame per control period in real
        time; the page answers each frame with the mentor's command (``{"command":
        [...]}``, each -1..1; a one-axis task also takes ``"force"``).
        The episode lands in the library as this mentor's demonstration."""
        import asyncio

        from .teleop import record, session_for
        await ws.accept()
        who = tokens.lookup(token)
        if who is None:
            await ws.send_json({"error": "unknown API token"})
            await ws.close(code=4401)
            return
        try:
            w = libs.get(name)
        except HTTPException as e:
            await ws.send_json({"error": e.detail})
            await ws.close(code=4404)
            return
        space = w.lib.space  # fixed for a library's life: no need to queue behind writes
        sess = session_for(space, np.random.default_rng())
        if sess is None:
            await ws.send_json({"error": f"no teleoperation for library {name!r}: no "
                                         "registered task with teleoperation has its states"})
            await ws.close(code=4422)
            return
        ts, xs, us = [], [], []
        reached = False
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            for k in range(sess.max_steps):
                await asyncio.sleep(max(0.0, t0 + k * sess.dt - loop.time()))
                x = sess.state()
                await ws.send_json({"t": k * sess.dt, **sess.frame()})
                msg = await asyncio.wait_for(ws.receive_json(), timeout=10)
                cmd = msg.get("command", [msg.get("force", 0.0)])
                cmd = [float(c) for c in (cmd if isinstance(cmd, list) else [cmd])][:sess.axes]
                cmd += [0.0] * (sess.axes - len(cmd))
                if not all(np.isfinite(cmd)):
                    raise ValueError("command must be finite")
                u, term, trunc, success = sess.step(cmd)
                ts.append(k * sess.dt)
                xs.append(x)
                us.append(u)
                if term:  # a terminal state: reached, or lost (info["success"] says which)
                    reached = success
                    break
                if trunc or msg.get("stop"):
                    break
        except (WebSocketDisconnect, asyncio.TimeoutError, ValueError, TypeError):
            pass
        if len(ts) < 2:
            return
        hz = len(ts) / max(loop.time() - t0, 1e-9)
        demo = record(sess, space, who[0], ts, xs, us, reached)
        r = await asyncio.wrap_future(w.submit(lambda lib: lib.add(demo)))
        total = await asyncio.wrap_future(w.submit(
            lambda lib: sum(d["new_cells"] for d in lib.demonstrations(mentor=who[0]))))
        try:
            await ws.send_json({"done": True, "demo_id": r.demo_id, "new_cells": r.new_cells,
                                "total_new_cells": total, "frames_per_s": hz,
                                "outcome": "success" if reached else "failure"})
            await ws.close()
        except (WebSocketDisconnect, RuntimeError):
            pass

    return app
