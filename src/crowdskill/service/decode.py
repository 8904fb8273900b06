"""Parquet uploads decoded in a worker process with a memory budget.

The service sizes a Parquet upload from its footer first (:func:`parquet_footer`), but
a footer is only what the file claims: one whose counts were forged lower than its
pages hold passes those checks, and Arrow decodes whatever the pages hold. So the
decode itself runs in a separate process whose data memory is capped at what it uses
once pyarrow is loaded plus a budget: a file that needs more fails there (Arrow's
or Python's MemoryError, or the worker dies) and is answered 413, and the service's own
memory is never at stake. The decode also stays off the event loop. A worker that
died is replaced on the next upload.
"""
from __future__ import annotations

import asyncio
import io
import multiprocessing
import resource
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from ..demonstrations import DemonstrationError

DECODE_BUDGET = 256 * 2 ** 20   # bytes a decode may add to its worker (20,000 points fit in 16 MiB)


class TooLarge(Exception):
    """The upload needed more memory to decode than the budget."""


class NotParquet(Exception):
    """Arrow could not read the upload."""


def _data_size():
    """The process's private writable memory now (bytes): what RLIMIT_DATA counts."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmData:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmData in /proc/self/status")


def _limit(budget):
    """Worker start: load what a decode needs, then cap the process's data (its private
    writable memory, heap and anonymous maps: RLIMIT_DATA) at what it uses now plus
    ``budget``. Not the address space (RLIMIT_AS): malloc's per-thread arenas reserve
    64 MiB of it each without using it, so a cap there fails decodes of any size."""
    import pyarrow as pa
    pa.set_cpu_count(1)  # Arrow's threads made now: a thread it cannot start under the
    pa.set_io_thread_count(1)  # cap would leave its read waiting for ever
    _decode(_tiny_parquet())
    cap = _data_size() + int(budget)
    _, hard = resource.getrlimit(resource.RLIMIT_DATA)
    resource.setrlimit(resource.RLIMIT_DATA, (cap if hard == resource.RLIM_INFINITY
                                              else min(cap, hard), hard))


def _tiny_parquet():
    import numpy as np

    from ..demonstrations import Demonstration
    from ..demonstrations.formats import write_parquet
    out = io.BytesIO()
    write_parquet([Demonstration(np.arange(3.0), np.zeros((3, 1)), np.zeros((3, 1)))], out)
    return out.getvalue()


def _decode(raw):
    """In the worker: the file's demonstrations, or why not, as plain tuples (an
    exception of a library need not survive pickling)."""
    from ..demonstrations.formats import read_parquet
    try:
        return "ok", read_parquet(io.BytesIO(raw))
    except DemonstrationError as e:
        return "demonstration", (e.field, e.message, e.row)
    except MemoryError as e:  # pyarrow's ArrowMemoryError is one too
        return "memory", str(e)
    except Exception as e:  # pyarrow's errors for bytes that are not Parquet
        return "invalid", f"{type(e).__name__}: {e}"


class ParquetDecoder:
    """``await decoder.read(raw) -> [Demonstration]`` in ``workers`` worker processes,
    each allowed ``budget`` bytes beyond its start. Raises :class:`TooLarge`,
    :class:`NotParquet` or the file's :class:`DemonstrationError`."""

    def __init__(self, budget=DECODE_BUDGET, workers=2):
        self.budget, self.workers = int(budget), int(workers)
        self._pool = None

    def _executor(self):
        if self._pool is None:  # spawned, not forked: the service runs threads
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_limit, initargs=(self.budget,))
        return self._pool

    async def read(self, raw):
        pool = self._executor()
        try:
            kind, value = await asyncio.wrap_future(pool.submit(_decode, bytes(raw)))
        except BrokenProcessPool:  # the worker died (killed for memory, or crashed)
            if self._pool is pool:
                self._pool = None
                pool.shutdown(wait=False, cancel_futures=True)
            raise TooLarge(f"decoding stopped its worker (budget {self.budget} bytes)")
        if kind == "ok":
            return value
        if kind == "demonstration":
            raise DemonstrationError(*value)
        if kind == "memory":
            raise TooLarge(f"decoding needs more than the budget of {self.budget} bytes")
        raise NotParquet(value)

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
