"""Parquet uploads decoded in a process of their own, with a memory budget and a time limit.

The service sizes a Parquet upload from its footer first (:func:`parquet_footer`), but
a footer is only what the file claims: one whose counts were forged lower than its
pages hold passes those checks, and Arrow decodes whatever the pages hold. So each
upload is decoded in a child process (forked from a server that has pyarrow loaded)
whose data memory (RLIMIT_DATA: heap and private writable maps, which Arrow's allocator
uses) is capped at what it uses before the decode plus a budget, and which is killed
past a time limit. A decode that needs more is answered 413 and costs the service
nothing; the body reaches the child as a memory-mapped file (file-backed pages do not
count toward the cap), and only what passes the service's limits (points, the library's
dimensions) comes back. Each upload has its own process, so one that fails takes no
other upload with it. Linux only (RLIMIT_DATA, /proc, prctl).
"""
from __future__ import annotations

import asyncio
import multiprocessing
import signal
import tempfile

from ..demonstrations import DemonstrationError

DECODE_BUDGET = 256 * 2 ** 20  # bytes a decode may add: ~100 a decoded value (to_pylist)
DECODE_SECONDS = 30.0
DECODES = 2                    # decodes at a time (each may use the budget)


class TooLarge(Exception):
    """The upload needed more memory or time to decode than allowed."""


class NotParquet(Exception):
    """Arrow could not read the upload."""


def _data_size():
    """The process's private writable memory now (bytes): what RLIMIT_DATA counts."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmData:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmData in /proc/self/status")


def _tiny_parquet(path):
    import numpy as np

    from ..demonstrations import Demonstration
    from ..demonstrations.formats import write_parquet
    write_parquet([Demonstration(np.arange(3.0), np.zeros((3, 1)), np.zeros((3, 1)))], path)


def _decode(path, max_points, dims):
    """The file's demonstrations within the limits, or why not, as plain tuples (an
    exception of a library need not survive pickling)."""
    import pyarrow as pa

    from ..demonstrations.formats import read_parquet
    try:
        with pa.memory_map(str(path)) as source:
            demos = read_parquet(source)
    except DemonstrationError as e:
        return "demonstration", (e.field, e.message, e.row)
    except MemoryError as e:  # pyarrow's ArrowMemoryError is one too
        return "memory", str(e)
    except Exception as e:  # pyarrow's errors for bytes that are not Parquet
        return "invalid", f"{type(e).__name__}: {e}"
    for d in demos:  # nothing bigger than the service takes goes back to it
        if len(d) > max_points:
            return "points", len(d)
        for field, want in zip(("states", "controls"), dims):
            got = getattr(d, field).shape[1]
            if got != want:
                return "demonstration", (field, f"must have {want} columns, got {got}", None)
    return "ok", demos


def _child(path, budget, max_points, dims, warm, conn):
    import ctypes
    import resource

    import pyarrow as pa
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: gone with its server
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
    pa.set_cpu_count(1)  # Arrow's threads started before the cap: a thread it cannot
    pa.set_io_thread_count(1)  # start under it would leave the read waiting for ever
    _decode(warm, 3, (1, 1))
    cap = _data_size() + int(budget)
    _, hard = resource.getrlimit(resource.RLIMIT_DATA)
    resource.setrlimit(resource.RLIMIT_DATA, (cap if hard == resource.RLIM_INFINITY
                                              else min(cap, hard), hard))
    conn.send(_decode(path, max_points, dims))


class ParquetDecoder:
    """``await decoder.read(raw, max_points, dims) -> [Demonstration]``: at most
    ``decodes`` at a time, each in its own process allowed ``budget`` bytes beyond its
    start and ``seconds`` of wall time. Raises :class:`TooLarge`, :class:`NotParquet` or
    the file's :class:`DemonstrationError`."""

    def __init__(self, budget=DECODE_BUDGET, seconds=DECODE_SECONDS, decodes=DECODES):
        self.budget, self.seconds, self.decodes = int(budget), float(seconds), int(decodes)
        self._ctx = self._slots = self._warm = None

    def _start(self):
        if self._ctx is None:
            _data_size()  # no /proc: say so now, not as every upload's 413
            ctx = multiprocessing.get_context("forkserver")  # the service runs threads
            ctx.set_forkserver_preload(["pyarrow.parquet", "crowdskill.demonstrations.formats"])
            self._warm = tempfile.NamedTemporaryFile(suffix=".parquet")
            _tiny_parquet(self._warm.name)
            self._ctx, self._slots = ctx, asyncio.Semaphore(self.decodes)

    async def read(self, raw, max_points, dims):
        """``dims``: the library's (state, control) dimensions."""
        self._start()
        async with self._slots:
            with tempfile.NamedTemporaryFile(suffix=".parquet") as f:
                f.write(raw)
                f.flush()
                kind, value = await asyncio.to_thread(self._run, f.name, max_points, dims)
        if kind == "ok":
            return value
        if kind == "demonstration":
            raise DemonstrationError(*value)
        if kind == "points":
            raise TooLarge(f"t: {value} points exceed the limit of {max_points}")
        if kind == "memory":
            raise TooLarge(f"decoding needs more than the budget of {self.budget} bytes")
        if kind == "died":
            raise TooLarge(f"decoding stopped its process (budget {self.budget} bytes)")
        if kind == "slow":
            raise TooLarge(f"decoding took longer than {self.seconds:g} s")
        raise NotParquet(value)

    def _run(self, path, max_points, dims):
        recv, send = self._ctx.Pipe(duplex=False)
        p = self._ctx.Process(target=_child, daemon=True, args=(
            path, self.budget, int(max_points), tuple(dims), self._warm.name, send))
        p.start()
        send.close()
        try:
            if not recv.poll(self.seconds):
                return "slow", None
            try:
                return recv.recv()
            except (EOFError, MemoryError):  # it died (of its cap), or its answer is huge
                return "died", None
        finally:
            recv.close()
            p.kill()
            p.join()

    def close(self):
        if self._warm is not None:
            self._warm.close()
            self._ctx = self._slots = self._warm = None
