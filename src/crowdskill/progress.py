"""Progress of long jobs: a tqdm bar on a terminal, and where stderr is a log (a job in
the background, CI) a line every ``LOG_SECONDS`` and at the end, with what the job says
so far (an evaluation's running success count). ``CROWDSKILL_PROGRESS=0`` silences
both, ``=1`` forces the bar."""
from __future__ import annotations

import os
import sys
import time

from tqdm import tqdm

LOG_SECONDS = 30.0


class LogLines:
    """tqdm's ``update``, ``set_postfix`` and ``close`` as log lines on ``stream``."""

    def __init__(self, total=None, desc="", unit="it", stream=None, every=LOG_SECONDS):
        self.total, self.desc, self.unit = total, desc, unit
        self.stream = stream or sys.stderr
        self.every, self.n, self.postfix = float(every), 0, {}
        self.t0 = self._last = time.monotonic()

    def update(self, n=1):
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every:
            self._last = now
            self._line(now)

    def set_postfix(self, **kw):
        self.postfix.update(kw)

    def _line(self, now):
        rate = self.n / max(now - self.t0, 1e-9)
        of = f"/{self.total}" if self.total else ""
        left = (f", {(self.total - self.n) / rate / 60:.0f} min left"
                if self.total and rate > 0 else "")
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(f"{time.strftime('%H:%M:%S')} {self.desc}: {self.n}{of} {self.unit} "
              f"({rate:.2f} {self.unit}/s{left}{extra})", file=self.stream, flush=True)

    def close(self):
        if self.n:
            self._line(time.monotonic())

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def bar(total=None, desc="", unit="it", **kw):
    mode = os.environ.get("CROWDSKILL_PROGRESS", "auto")
    if mode == "0":
        return tqdm(total=total, disable=True)
    if mode == "auto" and not sys.stderr.isatty():
        return LogLines(total, desc, unit)
    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True,
                mininterval=0.5, **kw)
