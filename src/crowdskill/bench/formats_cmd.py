"""``crowdskill bench formats``: a dataset of 100,000 frames written and imported in each
format a user brings (LeRobot v3.0, robomimic HDF5, Minari), timed phase by phase the
way ``crowdskill import`` runs them (read and validate, then one ``add_many`` into a new
SQLite library whose cells are a cover), and what the round trip changed (the largest
error of a state, a control, a time: LeRobot keeps float32, robomimic scales the
controls into [-1, 1]). Run it alone: it times."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ..evaluation import Provenance, write_result
from ..tables import table
from .library_cmd import crowd_demos

FORMATS = ("lerobot", "robomimic", "minari")
# issue 38's benchmark: a 100k-frame LeRobot dataset into a library in under 10 s
LEROBOT_GOAL_S = 10.0


def register(sub):
    p = sub.add_parser("formats", help="write and import a 100k-frame dataset in each format "
                                       "(LeRobot, robomimic, Minari): seconds and frames/s")
    p.add_argument("--frames", type=int, default=100_000,
                   help="frames in all (demonstrations of 1,000 frames, 12-D states)")
    p.add_argument("--formats", nargs="+", choices=FORMATS, default=list(FORMATS))
    p.add_argument("--json", type=Path, default=None)
    p.set_defaults(func=run)


def run(args):
    from ..jobs import dataset_cmds
    prov = Provenance()
    n = max(1, args.frames // 1000)
    # 12-D states along smooth trajectories at 100 Hz, the bottle's dimensions
    demos = crowd_demos(12, n, 1000, 0.012, seed=0)
    frames = sum(len(d) for d in demos)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = dataset_cmds.library_for(demos, str(tmp / "ref.sqlite"))
        for fmt in args.formats:
            out = tmp / (f"{fmt}.hdf5" if fmt == "robomimic" else fmt)
            t0 = time.perf_counter()
            dataset_cmds.write(fmt, demos, out, ref, dataset_id="bench/formats-v0")
            t1 = time.perf_counter()
            back = dataset_cmds.read(fmt, out, "bench/formats-v0")
            t2 = time.perf_counter()
            lib = dataset_cmds.library_for(back, str(tmp / f"{fmt}.sqlite"))
            lib.add_many(back)
            lib.close()
            t3 = time.perf_counter()
            cells = lib.n_cells
            assert len(back) == len(demos)
            err = {k: max(float(np.abs(getattr(a, k) - getattr(b, k)).max())
                          for a, b in zip(demos, back)) for k in ("states", "controls", "t")}
            rows.append({"format": fmt, "frames": frames, "write_s": t1 - t0,
                         "read_s": t2 - t1, "add_s": t3 - t2, "import_s": t3 - t1,
                         "frames_per_s": frames / (t3 - t1), "cells": cells,
                         "round_trip_error": err})
            print(f"{fmt}: import {rows[-1]['import_s']:.1f} s", flush=True)
        ref.close()
    print(table([[r["format"], r["frames"], r["write_s"], r["read_s"], r["add_s"],
                  r["import_s"], round(r["frames_per_s"]), r["cells"],
                  r["round_trip_error"]["states"], r["round_trip_error"]["controls"]]
                 for r in rows],
                ["format", "frames", "write s", "read s", "add s", "import s", "frames/s",
                 "cells", "state error", "control error"]))
    lerobot = next((r for r in rows if r["format"] == "lerobot"), None)
    out = {"demonstrations": n, "frames": frames, "state_dim": 12, "runs": rows,
           "lerobot_goal_s": LEROBOT_GOAL_S,
           "lerobot_goal_met": None if lerobot is None else lerobot["import_s"] < LEROBOT_GOAL_S}
    if args.json:
        write_result(args.json, out, prov)
    return 0
