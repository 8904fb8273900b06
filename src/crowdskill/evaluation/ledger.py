"""The test ledger: every evaluation on a test seed, one line each, never rewritten.

A result on a test seed is a held-out estimate only the first time that seed is
evaluated: a rule changed after a test run has seen it. Every job that evaluates on test
seeds (a bottle crowd, a Gym crowd, an OGBench dataset), whether or not it writes a
result file and wherever it writes it, appends one JSON line per seed to the one ledger
(:func:`ledger_path`: ``$CROWDSKILL_LEDGER``, else the checkout's
``benchmarks/results/test-ledger.jsonl``), before anything else can forget it::

    {"task": "bottle", "seed": 10000, "commit": "...", "dirty": false,
     "command": [...], "result_file": "bottle.json", "headline": {...},
     "time": "2026-12-24T12:00:00Z"}

:func:`seen` counts the evaluations per (task, seed); the README calls a row held-out
only where every one of its seeds was on its first evaluation.
"""
from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path

from .seeds import role_of

NAME = "test-ledger.jsonl"


def ledger_path():
    """The one ledger: ``$CROWDSKILL_LEDGER`` if set, else this checkout's
    ``benchmarks/results/test-ledger.jsonl``, else (an installed package)
    ``./crowdskill-data/test-ledger.jsonl``. One file, so that a run that writes its
    result elsewhere (a rerun's folder, no ``--json`` at all) is counted too."""
    if os.environ.get("CROWDSKILL_LEDGER"):
        return Path(os.environ["CROWDSKILL_LEDGER"])
    root = Path(__file__).resolve().parents[3]
    if (root / ".git").exists():
        return root / "benchmarks" / "results" / NAME
    return Path("crowdskill-data") / NAME


def record(result_file, task, seed, headline, prov):
    """Append one line for an evaluation of ``task`` on ``seed`` (nothing for a seed that
    is not a test seed); ``result_file``: where its result went (None: nowhere). Returns
    how many evaluations of this (task, seed) the ledger held before this one (0: this
    one is held-out)."""
    if role_of(seed, None) != "test":
        return None
    path = ledger_path()
    before = seen(path).get((task, int(seed)), 0)
    line = {"task": task, "seed": int(seed), "commit": prov.commit, "dirty": prov.dirty,
            "command": prov.argv,
            "result_file": None if result_file is None else str(result_file),
            "headline": headline, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(line, sort_keys=True) + "\n")
    return before


def entries(path):
    """Every line of the ledger at ``path`` (empty if there is none)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except ValueError as e:
                raise ValueError(f"{path}, line {k}: not JSON ({e})") from None
    return out


def seen(path):
    """``{(task, seed): evaluations}`` in the ledger at ``path``."""
    return Counter((e["task"], int(e["seed"])) for e in entries(path))
