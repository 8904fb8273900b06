"""The HTTP API (FastAPI). One process serves the libraries under a data folder; writes
to each library go through one writer thread, so concurrent uploads never interleave a
half-added demonstration, and an upload is answered 2xx only once committed."""
from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing
from pathlib import Path

import numpy as np
from fastapi import Depends, FastAPI, Header, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse

from ..demonstrations import Demonstration, DemonstrationError
from ..demonstrations.formats import PARQUET_NUMBERS, PARQUET_TEXT, parquet_footer
from ..library.store import IdempotencyConflict
from ..routing import NoRoute
from ..space import StateSpace
from .auth import RateLimiter, SharedRateLimiter, Tokens
from .decode import DECODE_BUDGET, DECODE_SECONDS, NotParquet, ParquetDecoder, TooLarge
from .libraries import Libraries, goal_of_request
from .teleop_socket import MAX_SESSIONS, Refused, serve_socket

MAX_BODY = 8 * 2 ** 20
MAX_POINTS = 20_000
MAX_KEY = 200
# a body not complete this long after its request began is dropped (408), however it
# trickles in: a client cannot hold a connection by sending a byte now and then
BODY_SECONDS = 60.0
MAX_ID = 2 ** 63 - 1  # the stores' integer ids: a larger one names nothing
JSON_INLINE = 256 * 2 ** 10  # a JSON body past this is parsed in a worker process
RATE_PER_MINUTE = 600
PARQUET_TYPES = ("application/vnd.apache.parquet", "application/x-parquet")


def json_demo_of(raw):
    """An upload's JSON body as ``(mentor it names or None, Demonstration)``, or
    ``("error", status, message)``: run in a process of its own for a large body (the
    parse and the array conversion hold the GIL, so a thread would stall the loop too)."""
    try:
        body = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        return "error", 400, f"body is not JSON: {type(e).__name__}: {str(e)[:200]}"
    if not isinstance(body, dict):
        return "error", 422, "demonstration: must be a JSON object"
    try:
        return "ok", body.get("mentor"), Demonstration.from_dict(
            {k: v for k, v in body.items() if k != "mentor"})
    except DemonstrationError as e:
        return "rejected", e.field, e.message, e.row
    except (TypeError, RecursionError) as e:
        return "error", 422, f"demonstration: {e}"


def rejected(e: DemonstrationError):
    """A demonstration that fails validation: 422 naming the field and row."""
    return HTTPException(422, {"field": e.field, "row": e.row, "message": str(e)})


def create_app(data_dir, rate_per_minute=RATE_PER_MINUTE, max_body=MAX_BODY,
               max_points=MAX_POINTS, max_teleop=MAX_SESSIONS, store=None,
               decode_budget=DECODE_BUDGET, decode_seconds=DECODE_SECONDS, teleop_port=None):
    """The app over the libraries and tokens under ``data_dir``, or, with ``store`` (a
    PostgreSQL URL), on that server. ``decode_budget``, ``decode_seconds``: the memory
    (bytes) and time a Parquet upload's decode may take, in its own process
    (:mod:`.decode`). ``teleop_port``: where the teleoperation process
    (:mod:`.teleop_app`) listens, on this host; the page connects its socket there
    (None: to this app's own ``/v1/teleop/NAME``)."""
    data = Path(data_dir)
    data.mkdir(parents=True, exist_ok=True)
    tokens = Tokens(store or data / "auth.sqlite")
    libs = Libraries(data, store)
    limiter = (SharedRateLimiter(store, rate_per_minute) if store
               else RateLimiter(rate_per_minute))
    decoder = ParquetDecoder(decode_budget, decode_seconds)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        try:
            yield
        finally:
            try:
                libs.close()
            finally:
                decoder.close()
                if "p" in pool:
                    pool.pop("p").shutdown(cancel_futures=True)

    # the schema and its pages need a token too, like every other request (docs/service.md):
    # served at /v1/openapi.json below, not by FastAPI's open defaults
    app = FastAPI(title="crowdskill", version="1", lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url=None,
                  description="Demonstration upload and skill synthesis for a crowd of mentors.")
    app.state.tokens, app.state.libraries = tokens, libs

    @app.middleware("http")
    async def body_limit(request: Request, call_next):
        n = request.headers.get("content-length")
        if n is not None and n.isdigit() and int(n) > max_body:
            return JSONResponse({"detail": f"body of {n} bytes exceeds {max_body}"}, 413)
        return await call_next(request)

    def mentor(authorization: str | None = Header(default=None)):
        scheme, _, token = (authorization or "").strip().partition(" ")
        # the scheme is case-insensitive (RFC 7235); a bare token is not a Bearer token
        who = tokens.lookup(token.strip()) if scheme.lower() == "bearer" else None
        if who is None:
            raise HTTPException(401, "missing or unknown API token (Authorization: Bearer ...)")
        # one bucket a mentor, however the token is spelt (spaces) or wherever it comes in
        if not limiter.allow(who[0]):
            raise HTTPException(429, f"more than {rate_per_minute} requests per minute")
        return who

    def admin(who=Depends(mentor)):
        if not who[1]:
            raise HTTPException(403, "this needs an admin token")
        return who

    async def raw_body(request: Request):
        """The body, read as it streams in and refused as soon as it passes ``max_body``
        (a chunked body has no Content-Length to check first)."""
        parts, n = [], 0
        stream = request.stream().__aiter__()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + BODY_SECONDS
        while True:
            try:
                chunk = await asyncio.wait_for(stream.__anext__(),
                                               max(0.0, deadline - loop.time()))
            except StopAsyncIteration:
                break
            except asyncio.TimeoutError:
                raise HTTPException(408, f"the body was not complete in {BODY_SECONDS:g} s"
                                    ) from None
            n += len(chunk)
            if n > max_body:
                raise HTTPException(413, f"body exceeds {max_body} bytes")
            parts.append(chunk)
        return b"".join(parts)

    async def json_body(request: Request):
        raw = await raw_body(request)
        try:
            return json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
            raise HTTPException(400, f"body is not JSON: {type(e).__name__}: "
                                     f"{str(e)[:200]}") from None

    pool = {}

    async def parsed_demo(raw):
        """:func:`json_demo_of` here for a small body, in a worker process for a large
        one (an 8 MiB body held every client for about 2 s on the event loop)."""
        if len(raw) <= JSON_INLINE:
            return json_demo_of(raw)
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool
        if "p" not in pool:
            pool["p"] = ProcessPoolExecutor(
                2, mp_context=multiprocessing.get_context("forkserver"))
        try:
            return await asyncio.get_running_loop().run_in_executor(pool["p"], json_demo_of,
                                                                    raw)
        except BrokenProcessPool:  # a worker died (killed, out of memory): a new pool
            pool.pop("p").shutdown(wait=False, cancel_futures=True)
            raise HTTPException(503, "the parsing worker died; send it again",
                                headers={"Retry-After": "1"}) from None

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
        await asyncio.to_thread(libs.create, name, params)
        return {"name": name}

    async def parquet_demo(request: Request, who, h):
        """A long demonstration as one Parquet episode (the upload file of
        ``crowdskill.demonstrations.write_parquet``)."""
        import io
        raw = await raw_body(request)
        try:  # sized from the footer: a small file may decode to a huge table
            columns, rows = parquet_footer(io.BytesIO(raw))
        except Exception as e:  # pyarrow's errors for bytes that are not Parquet
            raise HTTPException(400, f"body is not Parquet: {e}") from None
        if rows > max_points:
            raise HTTPException(413, f"t: {rows} points exceed the limit of {max_points}")
        dims = (h.space.dim, h.controls.dim)
        width = dict(zip(("observation.state", "action"), dims))
        for col, (values, size) in columns.items():  # only the columns read_parquet reads
            if col in PARQUET_TEXT and size > max_body:
                raise HTTPException(413, f"{col}: {size} bytes decoded exceed the limit of "
                                         f"{max_body}")
            if col in PARQUET_NUMBERS and values > rows * width.get(col, 1):
                raise HTTPException(413, f"{col}: {values} values in {rows} rows; the "
                                         f"library takes {width.get(col, 1)} a row")
        try:  # the footer may lie: decoded in a process of its own, capped
            demos = await decoder.read(raw, max_points, dims)
        except TooLarge as e:
            raise HTTPException(413, f"body: {e}") from None
        except NotParquet as e:
            raise HTTPException(400, f"body is not Parquet: {e}") from None
        if len(demos) != 1:
            raise HTTPException(422, f"episode_index: one demonstration per upload, got {len(demos)}")
        demo = demos[0]
        if demo.mentor not in ("anonymous", who[0]):
            raise HTTPException(403, f"mentor: this token belongs to {who[0]!r}")
        demo.mentor = who[0]
        return demo

    async def json_demo(request: Request, who):
        r = await parsed_demo(await raw_body(request))
        if r[0] == "error":
            raise HTTPException(r[1], r[2])
        if r[0] == "rejected":
            raise DemonstrationError(*r[1:])
        _, named, demo = r
        if named not in (None, who[0]):
            raise HTTPException(403, f"mentor: this token belongs to {who[0]!r}")
        demo.mentor = who[0]
        return demo

    @app.post("/v1/demonstrations", status_code=201)
    async def upload(request: Request, library: str, who=Depends(mentor),
                     idempotency_key: str | None = Header(default=None)):
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        h = await asyncio.to_thread(libs.get, library)
        try:
            demo = await (parquet_demo(request, who, h) if ctype in PARQUET_TYPES
                          else json_demo(request, who))
        except DemonstrationError as e:
            raise rejected(e) from None
        except TypeError as e:
            raise HTTPException(422, f"demonstration: {e}") from None
        if len(demo) > max_points:
            raise HTTPException(413, f"t: {len(demo)} points exceed the limit of {max_points}")
        if idempotency_key is not None and not 0 < len(idempotency_key) <= MAX_KEY:
            raise HTTPException(422, f"Idempotency-Key: 1 to {MAX_KEY} characters")
        # the pair, encoded so that no two (mentor, key) pairs give the same string
        key = None if idempotency_key is None else json.dumps([who[0], idempotency_key])
        try:
            return await h.upload(demo, key)
        except DemonstrationError as e:
            raise rejected(e) from None
        except IdempotencyConflict as e:
            raise HTTPException(409, str(e)) from None

    def no_such(demo_id, who):
        return HTTPException(404, f"no demonstration {demo_id} of {who[0]!r}")

    @app.get("/v1/demonstrations/{demo_id}")
    async def demonstration(demo_id: int, library: str, who=Depends(mentor)):
        """One of this mentor's uploads: whether the library has built it yet, and the
        new cells it brought (an upload to a logged library is answered ``queued``)."""
        if not 0 < demo_id <= MAX_ID:
            raise no_such(demo_id, who)
        h = await asyncio.to_thread(libs.get, library)
        s = await asyncio.to_thread(h.status, demo_id)
        if s is None or s["mentor"] != who[0]:
            raise no_such(demo_id, who)
        return {"id": demo_id, **{k: v for k, v in s.items() if k != "mentor"}}

    @app.get("/v1/libraries/{name}")
    async def stats(name: str, who=Depends(mentor)):
        h = await asyncio.to_thread(libs.get, name)
        # the spaces too: what a client (the teleoperation process) builds its requests on
        return {**await asyncio.to_thread(h.read, lambda lib: lib.stats()),
                "space": h.space.to_dict(), "controls": h.controls.to_dict()}

    @app.get("/v1/libraries/{name}/demonstrations")
    async def mine(name: str, who=Depends(mentor)):
        h = await asyncio.to_thread(libs.get, name)
        rows = await asyncio.to_thread(h.mine, who[0])
        return {"mentor": who[0], "demonstrations": rows,
                "new_cells": sum(r["new_cells"] for r in rows)}

    @app.delete("/v1/libraries/{name}/demonstrations/{demo_id}")
    async def delete(name: str, demo_id: int, who=Depends(mentor)):
        h = await asyncio.to_thread(libs.get, name)
        own = {r["id"] for r in await asyncio.to_thread(h.mine, who[0])}
        try:
            if demo_id not in own:
                raise KeyError(demo_id)
            await h.delete(demo_id)
        except KeyError:  # not this mentor's, or deleted meanwhile by a concurrent request
            raise no_such(demo_id, who) from None
        return {"deleted": demo_id}

    @app.post("/v1/libraries/{name}/route")
    async def route(name: str, request: Request, who=Depends(mentor)):
        body = await json_body(request)

        def run(lib):
            try:
                start = np.asarray(body["start"], np.float64)
                goal = goal_of_request(lib.space, body["goal"])
                via = [np.asarray(v, np.float64) for v in body.get("via", [])]
                return lib.route(start, goal, via).to_dict()
            except NoRoute as e:
                raise HTTPException(404, {"leg": e.leg, "message": str(e)}) from None
            except (KeyError, TypeError, ValueError) as e:
                raise HTTPException(422, f"route request: {e}") from None
        if not isinstance(body, dict):
            raise HTTPException(422, "route request: a JSON object")
        h = await asyncio.to_thread(libs.get, name)
        return await asyncio.to_thread(h.read, run)

    @app.get("/v1/me")
    async def me(who=Depends(mentor)):
        """Whose token this is (what a client such as the teleoperation process asks
        before it acts for the mentor)."""
        return {"mentor": who[0], "admin": bool(who[1])}

    @app.get("/v1/health", include_in_schema=False)
    async def health():
        """Up or not, for a load balancer or a start-up wait: the one answer without a
        token, and it says nothing else."""
        return {"ok": True}

    @app.get("/v1/openapi.json", include_in_schema=False)
    async def schema(who=Depends(mentor)):
        """The API's OpenAPI schema, for a mentor's tools (a token, as everywhere)."""
        return app.openapi()

    @app.get("/teleop", response_class=HTMLResponse, include_in_schema=False)
    async def teleop_page():
        page = (Path(__file__).with_name("static") / "teleop.html").read_text()
        if teleop_port:  # the page connects its socket there (crowdskill serve's default)
            page = page.replace('<meta name="teleop-port" content="">',
                                f'<meta name="teleop-port" content="{int(teleop_port)}">', 1)
        return page

    # the page's scripts (its 3-D view and the three.js it vendors): the page loads
    # nothing from anywhere but this service, and like the page they need no token
    from starlette.staticfiles import StaticFiles
    app.mount("/static", StaticFiles(directory=Path(__file__).with_name("static")),
              name="static")

    sessions = {"active": 0}

    async def open_session(token, name):
        # both may be a round trip to the PostgreSQL server: off the event loop
        who = await asyncio.to_thread(tokens.lookup, token)
        if who is None:
            raise Refused("unknown API token", 4401)
        if not await asyncio.to_thread(limiter.allow, who[0]):
            raise Refused(f"more than {rate_per_minute} requests per minute", 4429)
        try:
            return who, await asyncio.to_thread(libs.get, name)
        except HTTPException as e:  # 404 no such library -> 4404, ...
            raise Refused.of(e) from None

    @app.websocket("/v1/teleop/{name}")
    async def teleop(ws: WebSocket, name: str):
        """The library's task (the registered task with its state space,
        :mod:`crowdskill.tasks`) simulated here, one frame per control period in real
        time (:mod:`.teleop_socket`; ``crowdskill serve`` also runs it in a process of
        its own, :mod:`.teleop_app`). The page's first message is ``{"token": ...}``;
        it answers each frame with the mentor's command (``{"command": [...]}``, each
        -1..1; a one-axis task also takes ``"force"``). The episode lands in the library
        as this mentor's demonstration. A malformed message is answered (``{"error"}``)
        and the socket closed (4400); at most ``max_teleop`` sessions run at once
        (4429)."""
        await serve_socket(ws, name, open_session, sessions, max_teleop)

    return app
