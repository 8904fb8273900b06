"""The teleoperation process: the page's sockets (:mod:`.teleop_socket`) served apart from
the API, which it reaches over HTTP with the mentor's own token, as any client would.

Why a process of its own: storing a large demonstration is about 0.7 s of Python in the
API's writer thread (the archive's admission of every segment), and the API's event loop,
which needs the GIL for every frame of every session, starved: a frame-time p99 of 133 ms
while 8 MiB uploads arrived, 22 ms without. Here the frames and the simulations share
their GIL with nothing else. ``crowdskill serve`` starts this process beside the API
(``--teleop-port``); the page learns the port from its head.
"""
from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import socket
import sys

from fastapi import FastAPI, HTTPException, WebSocket

from .api_client import ApiLibrary
from .teleop_socket import MAX_SESSIONS, Refused, serve_socket

PORT_TAKEN = 75  # the process's exit status when its port is taken (EX_TEMPFAIL)


def create_teleop_app(api, max_teleop=MAX_SESSIONS, parent=None, ready=None):
    """The teleoperation sockets (``/v1/teleop/NAME``, the protocol of
    :mod:`.teleop_socket`) over the API at ``api``. ``parent``: a process id; the app's
    process exits when that process is gone, however it went (a SIGKILL leaves no one
    to stop it). ``ready``: an event set once the app serves."""

    @contextlib.asynccontextmanager
    async def lifespan(app):
        async def orphaned():
            while os.getppid() == parent:
                await asyncio.sleep(1.0)
            os._exit(0)
        watch = asyncio.create_task(orphaned()) if parent is not None else None
        if ready is not None:
            ready.set()
        yield
        if watch is not None:
            watch.cancel()

    app = FastAPI(title="crowdskill teleoperation", docs_url=None, redoc_url=None,
                  openapi_url=None, lifespan=lifespan)
    sessions = {"active": 0}

    async def open_session(token, name):
        try:
            return await asyncio.to_thread(_connect, api, name, token)
        except HTTPException as e:  # 401 unknown token, 404 no library, 429 its rate
            raise Refused.of(e) from None

    @app.websocket("/v1/teleop/{name}")
    async def teleop(ws: WebSocket, name: str):
        await serve_socket(ws, name, open_session, sessions, max_teleop)

    @app.get("/v1/health", include_in_schema=False)
    async def health():
        return {"ok": True}

    return app


def _connect(api, name, token):
    h = ApiLibrary(api, name, token).connect()
    return (h.mentor, False), h


def run(api, host, port, parent, ws_max_size, ready):
    """The process's body (``crowdskill serve`` starts it): its socket bound here, so
    that a taken port is told apart (exit status :data:`PORT_TAKEN`) from a failure."""
    import uvicorn
    family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as e:
        sys.exit(PORT_TAKEN if e.errno == errno.EADDRINUSE else 1)
    config = uvicorn.Config(create_teleop_app(api, parent=parent, ready=ready),
                            log_level="warning", ws_max_size=ws_max_size)
    uvicorn.Server(config).run(sockets=[sock])
