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


def start_teleop(host, api_port, port, ws_max_size, timeout=60, taken_for=5.0):
    """This process (:func:`run`) on ``host:port``, a client of the API at ``api_port``
    on the same host, started from the API's (``crowdskill serve``); returned once it
    serves. A taken port is tried again for ``taken_for`` seconds (a killed server's
    teleoperation process lets go of it within a second of seeing its parent gone)."""
    import multiprocessing
    import time
    local = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    api = f"http://{f'[{local}]' if ':' in local else local}:{api_port}"
    ctx = multiprocessing.get_context("spawn")
    t0 = time.monotonic()
    while True:
        ready = ctx.Event()
        child = ctx.Process(target=run, args=(api, host, port, os.getpid(), ws_max_size,
                                              ready), daemon=True, name="crowdskill-teleop")
        child.start()
        while child.is_alive() and not ready.wait(0.1):
            if time.monotonic() - t0 > timeout:
                child.terminate()
                raise SystemExit(f"serve: the teleoperation process did not start in "
                                 f"{timeout:g} s")
        if ready.is_set():
            return child
        child.join()
        if child.exitcode != PORT_TAKEN:
            raise SystemExit(f"serve: the teleoperation process failed (exit status "
                             f"{child.exitcode}); its error is above")
        if time.monotonic() - t0 > taken_for:
            raise SystemExit(f"serve: the teleoperation port {port} is taken; --teleop-port "
                             "picks another, 0 serves the page's sockets in the API's "
                             "process")
        time.sleep(0.2)
