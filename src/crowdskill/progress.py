"""Progress bars for long jobs (tqdm on stderr; silent when not a terminal unless asked)."""
from __future__ import annotations

import os
import sys

from tqdm import tqdm


def bar(total=None, desc="", unit="it", **kw):
    disable = os.environ.get("CROWDSKILL_PROGRESS", "auto")
    off = disable == "0" or (disable == "auto" and not sys.stderr.isatty())
    return tqdm(total=total, desc=desc, unit=unit, disable=off, leave=False,
                dynamic_ncols=True, mininterval=0.5, **kw)
