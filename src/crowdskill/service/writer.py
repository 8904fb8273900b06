"""One library's writes in one thread, reads beside each other: what keeps a crowd's
concurrent uploads from interleaving a half-added demonstration, and reads from waiting
behind them."""
from __future__ import annotations

import queue
import threading
from concurrent.futures import Future

from fastapi import HTTPException


class Busy(HTTPException):
    """The writer's queue is full: 503, try again shortly."""

    def __init__(self, depth):
        super().__init__(503, f"the library's writer has {depth} requests waiting; try again",
                         headers={"Retry-After": "1"})


class Closed(HTTPException):
    """The library closed (the service is stopping): 503, try again shortly."""

    def __init__(self):
        super().__init__(503, "the library is closed: the service is stopping; try again",
                         headers={"Retry-After": "1"})


class SharedLock:
    """Many readers or one writer. Readers wait only for a write in progress, and a
    reader that waits goes before the next write: the one writer thread goes from write
    to write and would otherwise take the lock back before a woken reader could (reads
    are short and rate-limited, so they cannot hold the writer off for long)."""

    def __init__(self):
        self._c = threading.Condition()
        self._readers, self._waiting_readers, self._writing = 0, 0, False

    def shared(self):
        return _Hold(self._acquire_shared, self._release_shared)

    def exclusive(self):
        return _Hold(self._acquire_exclusive, self._release_exclusive)

    def _acquire_shared(self):
        with self._c:
            self._waiting_readers += 1
            self._c.wait_for(lambda: not self._writing)
            self._waiting_readers -= 1
            self._readers += 1

    def _release_shared(self):
        with self._c:
            self._readers -= 1
            self._c.notify_all()

    def _acquire_exclusive(self):
        with self._c:
            self._c.wait_for(lambda: not (self._writing or self._readers
                                          or self._waiting_readers))
            self._writing = True

    def _release_exclusive(self):
        with self._c:
            self._writing = False
            self._c.notify_all()


class _Hold:
    def __init__(self, acquire, release):
        self.acquire, self.release = acquire, release

    def __enter__(self):
        self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


class Writer:
    """The one thread that writes to a library; ``submit(fn)`` returns a Future, or
    raises :class:`Busy` when ``max_queue`` requests already wait (a crowd that uploads
    faster than the library can take is told so, not buffered without bound).
    ``read(fn)`` runs a read in the caller's thread, beside other reads, waiting at most
    for the one write in progress, never for the queue of writes behind it."""

    def __init__(self, lib, max_queue=256):
        self.lib = lib
        self.q = queue.Queue(maxsize=max_queue)
        self.lock = SharedLock()
        self.closed = False
        self._closing = threading.Lock()  # a write queued after close()'s marker never runs
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self):
        while True:
            item = self.q.get()
            if item is None:  # close(): every write queued before it is done
                return
            fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue  # its request was cancelled before the write began: not made
            try:
                with self.lock.exclusive():
                    result = fn(self.lib)
                fut.set_result(result)
            except BaseException as e:  # delivered to the waiting request
                fut.set_exception(e)

    def read(self, fn):
        with self.lock.shared():
            if self.closed:
                raise Closed()
            return fn(self.lib)

    def submit(self, fn):
        fut = Future()
        with self._closing:
            if self.closed:
                raise Closed()
            try:
                self.q.put_nowait((fn, fut))
            except queue.Full:
                raise Busy(self.q.maxsize) from None
        return fut

    def close(self):
        """Finish every write already queued, then close the library (its index snapshot
        is written and its write lock released)."""
        with self._closing:
            if self.closed:
                return
            self.closed = True
        if self.t.is_alive():
            self.q.put(None)  # waits for room: the queue's writes are not dropped
            self.t.join()
        with self.lock.exclusive():
            self.lib.close()
