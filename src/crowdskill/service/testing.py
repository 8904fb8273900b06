"""A real server in a subprocess, for tests and the service benchmark."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import httpx


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Process:
    """A crowdskill command in a subprocess: ``kill()`` sends SIGKILL, ``stop()``
    terminates, ``start()`` (re)starts."""

    proc = None

    def kill(self):
        self.proc.kill()
        self.proc.wait()

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


class Server(_Process):
    """``crowdskill serve`` on loopback."""

    def __init__(self, data, port=None, libraries=("block",), rate_per_minute=100_000,
                 store=None, teleop_port=None):
        self.data, self.port = str(data), port or free_port()
        self.libraries, self.rate, self.store = libraries, rate_per_minute, store
        self.proc = None
        self.url = f"http://127.0.0.1:{self.port}"
        # the teleoperation process's (0: the API's own sockets)
        self.teleop_port = free_port() if teleop_port is None else teleop_port
        self.teleop_url = f"http://127.0.0.1:{self.teleop_port or self.port}"

    def start(self, timeout=60):
        cmd = [sys.executable, "-m", "crowdskill.cli", "serve", "--data", self.data,
               "--port", str(self.port), "--teleop-port", str(self.teleop_port),
               "--rate-per-minute", str(self.rate)]
        for lib in self.libraries:
            cmd += ["--library", lib]
        if self.store:
            cmd += ["--store", self.store]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.proc.stderr.read().decode()[-2000:]}")
            try:
                if httpx.get(self.url + "/v1/health", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.2)
        raise TimeoutError("server did not start")


class Builder(_Process):
    """``crowdskill build --store STORE --library NAME`` (the one builder of a library
    that ``serve --store`` processes log to)."""

    def __init__(self, store, library, publish_seconds=0.5):
        self.store, self.library, self.publish_seconds = store, library, publish_seconds

    def start(self):
        cmd = [sys.executable, "-m", "crowdskill.cli", "build", "--store", self.store,
               "--library", self.library, "--publish-seconds", str(self.publish_seconds)]
        self.proc = subprocess.Popen(cmd, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        return self


def wait_built(client, demo_id, library, headers, timeout=30):
    """Poll ``GET /v1/demonstrations/ID`` until the library has built the upload;
    returns its status."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        r = client.get(f"/v1/demonstrations/{demo_id}", params={"library": library},
                       headers=headers)
        if r.status_code == 200 and r.json()["built"]:
            return r.json()
        time.sleep(0.1)
    raise TimeoutError(f"demonstration {demo_id} was not built within {timeout} s")


def add_mentor(data, name, admin=False, store=None):
    from pathlib import Path

    from .auth import Tokens
    Path(data).mkdir(parents=True, exist_ok=True)
    return Tokens(store or Path(data) / "auth.sqlite").add(name, admin=admin)
