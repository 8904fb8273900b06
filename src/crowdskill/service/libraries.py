"""The libraries a service process serves, by name, and what a request may do with one.

Two kinds, one interface (``space``, ``controls``, ``upload``, ``status``, ``mine``, ``delete``,
``read``, ``routes_from``):

- :class:`LocalLibrary` (the embedded default, SQLite files under the data folder): this
  process builds the library. Writes go through one writer thread (:mod:`.writer`), and
  an upload is answered once its cells and segments are committed, with their counts.
- :class:`LoggedLibrary` (``--store postgresql://...``): this process is one of any
  number of ingest processes. An upload is validated and appended to the library's log
  and answered ``queued``; the library's one builder (``crowdskill build``) applies it.
  Reads (stats, routes) use the newest published snapshot and never wait for the builder.
"""
from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import numpy as np

from fastapi import HTTPException

from ..goals import Region
from ..library import KnowledgeLibrary
from ..library.builder import LogWriter
from ..library.store import LibraryLocked, store_exists
from ..routing import NoRoute
from .writer import Closed, Writer


def goal_of_request(space, g):
    """A goal as the service's requests write it, on ``space``: a state (a list of
    numbers), ``{"region": {name: [low, high], ...}}``, or ``"task"``, the goal of the
    registered task whose states these are (:mod:`crowdskill.tasks`; a predicate such
    as the bottle's cannot travel in a request). Raises ValueError naming what is
    wrong."""
    if isinstance(g, str):
        from ..tasks import for_space
        task = for_space(space) if g == "task" else None
        if task is None or task.goal is None:
            raise ValueError(f"goal {g!r}: the one word a goal may be is \"task\", where a "
                             "registered task with this library's states has a goal")
        return task.goal()
    if isinstance(g, dict):
        if not isinstance(g.get("region"), dict):
            raise ValueError("goal: a state, {\"region\": {name: [low, high]}} or \"task\"")
        return Region(space, g["region"])
    return np.asarray(g, np.float64)


def routes(lib, start, goal):
    """Whether ``lib`` routes from ``start`` to ``goal`` (a request's form,
    :func:`goal_of_request`)."""
    try:
        lib.route(np.asarray(start, np.float64), goal_of_request(lib.space, goal))
        return True
    except NoRoute:
        return False


def library_location(root, name, store=None):
    """Where library ``name`` lives: ``ROOT/libraries/NAME.sqlite``, or the PostgreSQL
    server ``store``."""
    if store is not None:
        from ..library.store_postgres import location
        return location(store, name)
    return str(Path(root) / "libraries" / f"{name}.sqlite")


class _Handle:
    """What both kinds answer alike, over their own ``read``."""

    def routes_from(self, start, goal):
        """Whether the library routes from ``start`` to ``goal`` (:func:`routes`)."""
        return self.read(lambda lib: routes(lib, start, goal))


class LocalLibrary(_Handle):
    """A library this process writes, through one writer thread."""

    def __init__(self, lib):
        self.writer = Writer(lib)
        self.space, self.controls = lib.space, lib.controls

    async def upload(self, demo, key):
        r = await asyncio.wrap_future(self.writer.submit(
            lambda lib: lib.add(demo, idempotency_key=key)))
        return {"id": r.demo_id, "new_cells": r.new_cells, "segments": r.segments,
                "duplicate": r.duplicate, "queued": False}

    def status(self, demo_id):
        return self.writer.read(lambda lib: lib.demonstration_status(demo_id))

    def mine(self, mentor):
        return self.writer.read(lambda lib: lib.demonstrations(mentor=mentor))

    async def delete(self, demo_id):
        await asyncio.wrap_future(self.writer.submit(
            lambda lib: lib.delete_demonstration(demo_id)))

    def read(self, fn):
        return self.writer.read(fn)

    def close(self):
        self.writer.close()


class LoggedLibrary(_Handle):
    """A library whose log this process appends to; its builder runs elsewhere."""

    def __init__(self, location):
        self._log = LogWriter(location)
        self.space, self.controls = self._log.space, self._log.controls

    @property
    def log(self):
        if self._log is None:  # a request that held this handle across the shutdown
            raise Closed()
        return self._log

    async def upload(self, demo, key):
        demo_id, duplicate = await asyncio.to_thread(self.log.append, demo, key)
        # the builder counts the cells later: GET /v1/demonstrations/ID says
        return {"id": demo_id, "new_cells": None, "segments": None, "duplicate": duplicate,
                "queued": True}

    def status(self, demo_id):
        return self.log.status(demo_id)

    def mine(self, mentor):
        return self.log.demonstrations(mentor)

    async def delete(self, demo_id):
        if not await asyncio.to_thread(self.log.delete, demo_id):
            raise KeyError(f"no demonstration {demo_id}")

    def read(self, fn):
        lib = self.log.library()
        if lib is None:
            raise HTTPException(503, "the library's builder has published no snapshot yet "
                                     "(is `crowdskill build` running?)",
                                headers={"Retry-After": "1"})
        return fn(lib)

    def close(self):
        log, self._log = self._log, None
        if log is not None:
            log.close()


class Libraries:
    """The libraries under ``root`` (or on the PostgreSQL server ``store``), opened on
    first use."""

    def __init__(self, root, store=None):
        self.root, self.store = Path(root), store
        (self.root / "libraries").mkdir(parents=True, exist_ok=True)
        self.open = {}
        # ``open`` is written only under its name's lock, once a handle is whole, and
        # read without one (a dict read is atomic); ``lock`` guards ``_opening``
        self.lock = threading.Lock()
        self._opening = {}            # name -> the lock held while that library opens
        self.closed = False           # close() began: nothing opens any more

    def path(self, name):
        from ..library.store_postgres import NAME
        if not isinstance(name, str) or not NAME.match(name):
            raise HTTPException(422, f"library name {name!r}: a string of ASCII letters, "
                                     "digits, - and _ (at most 48)")
        return library_location(self.root, name, self.store)

    def _handle(self, p, lib=None):
        if self.store is not None:
            if lib is not None:
                lib.close()  # made here; its builder writes it from now on
            return LoggedLibrary(p)
        return LocalLibrary(lib if lib is not None else KnowledgeLibrary.open(p))

    def _lock_for(self, name):
        with self.lock:
            return self._opening.setdefault(name, threading.Lock())

    def get(self, name):
        """The open library ``name``, opened on first use. Opening holds that name's
        lock only: a slow open (a large library, a busy server) does not hold up
        requests for the libraries already open or for others opening."""
        lib = self.open.get(name)
        if lib is not None:
            return lib
        p = self.path(name)
        if not store_exists(p):  # before a lock is made for it: names cost nothing
            raise HTTPException(404, f"no library {name!r}")
        with self._lock_for(name):
            self._refuse_if_closed()
            if name not in self.open:
                if not store_exists(p):  # a create that failed meanwhile removed it
                    raise HTTPException(404, f"no library {name!r}")
                try:
                    self.open[name] = self._handle(p)
                except LibraryLocked:  # another process writes it (its details stay here)
                    raise HTTPException(409, f"library {name!r} is open for writing in "
                                             "another process; try again when it is "
                                             "closed") from None
            return self.open[name]

    def _refuse_if_closed(self):
        if self.closed:
            raise HTTPException(503, "the service is stopping", headers={"Retry-After": "1"})

    def close(self):
        """Close every open library (at the app's shutdown): queued writes finish, the
        index snapshots are written and the write locks released. A library still
        opening finishes first and is closed too; one that fails to close does not keep
        the others open (the first error is raised once all are done)."""
        self.closed = True
        with self.lock:
            names = list(self._opening)  # every name that ever opened or began to
        errors = []
        for name in names:
            with self._lock_for(name):
                lib = self.open.pop(name, None)
                if lib is not None:
                    try:
                        lib.close()
                    except Exception as e:  # noqa: BLE001 - raised below, after the rest
                        errors.append(e)
        if errors:
            raise errors[0]

    def create(self, name, params):
        p = self.path(name)
        with self._lock_for(name):
            self._refuse_if_closed()
            if store_exists(p):
                raise HTTPException(409, f"library {name!r} exists")
            try:  # the constructor checks its parameters before it makes the file
                lib = KnowledgeLibrary(path=p, **params)
            except (TypeError, ValueError) as e:
                if self.store is None:  # never leave a half-made library
                    for f in Path(p).parent.glob(Path(p).name + "*"):
                        if f.suffix != ".lock":  # another process may hold it
                            f.unlink()
                raise HTTPException(422, f"library definition: {e}") from None
            self.open[name] = self._handle(p, lib)
