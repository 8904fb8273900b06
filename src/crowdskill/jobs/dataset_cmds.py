"""``crowdskill import FORMAT PATH --library LIB`` and ``crowdskill export FORMAT LIB OUT``:
the dataset formats robot-learning people have (LeRobot, Minari, robomimic, OGBench), in
and out of a knowledge library.

An import reads the whole dataset, validates every demonstration against the library's
spaces, then adds them in one ``add_many`` (a malformed file is refused with the file,
episode, field and row named, and the library is unchanged). A library that does not
exist yet is made: from ``--task``'s spaces and library defaults, or from the data (the
dataset's names, each range the data's own widened by 5 %, the cell size by the
documented rule, cells a cover). An export writes every logged demonstration that is not
withdrawn.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

FORMATS = ("lerobot", "minari", "robomimic")
EXPORTS = (*FORMATS, "ogbench")
WHAT = {"lerobot": "a LeRobot dataset's root folder (v3.0 or v2.1)",
        "minari": "a Minari datasets root (what MINARI_DATASETS_PATH names) holding one "
                  "dataset, or name it with --dataset-id",
        "robomimic": "a robomimic .hdf5 file"}
OUT = {"lerobot": "the new dataset's root folder (v3.0)",
       "minari": "the datasets root to write under (the id: --dataset-id)",
       "robomimic": "the new .hdf5 file", "ogbench": "the new .npz file"}
FIXED_RATE = ("LeRobot assumes one frame rate: a demonstration sampled otherwise is "
              "refused with its episode named (it is not resampled)")


def register(sub_import, sub_export):
    for fmt in FORMATS:
        p = sub_import.add_parser(fmt, help=f"read {WHAT[fmt]} into a knowledge library")
        p.add_argument("path", help=WHAT[fmt])
        p.add_argument("--library", required=True,
                       help="the library file (made if missing), or a name with --store")
        p.add_argument("--store", default=None, metavar="postgresql://...")
        p.add_argument("--task", default=None,
                       help="a registered task (bottle, block, ...) whose spaces and library "
                            "defaults a new library takes (default: from the data)")
        if fmt == "minari":
            p.add_argument("--dataset-id", default=None)
        p.set_defaults(func=_import, format=fmt)
    for fmt in EXPORTS:
        p = sub_export.add_parser(fmt, help=f"write a library's demonstrations as {fmt}"
                                  + (f" ({FIXED_RATE})" if fmt == "lerobot" else ""))
        p.add_argument("library", help="the library file, or a name with --store")
        p.add_argument("out", help=OUT[fmt])
        p.add_argument("--store", default=None, metavar="postgresql://...")
        if fmt == "minari":
            p.add_argument("--dataset-id", default=None,
                           help="default: crowdskill/<the library's name>-v0")
        p.set_defaults(func=_export, format=fmt)


def read(fmt, path, dataset_id=None):
    """The demonstrations of a dataset in format ``fmt`` at ``path``."""
    from ..demonstrations import lerobot, minari_io, robomimic
    if not Path(path).exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if fmt == "lerobot":
        return lerobot.read_lerobot(path)
    if fmt == "minari":
        return minari_io.read_minari(path, dataset_id)
    if fmt == "robomimic":
        return robomimic.read_robomimic(path)
    raise ValueError(f"unknown format {fmt!r}")


def write(fmt, demos, out, lib, dataset_id=None):
    """Write ``demos`` (of library ``lib``) in format ``fmt`` to ``out``."""
    from ..demonstrations import lerobot, minari_io, robomimic
    sp, ct = lib.space, lib.controls
    if fmt == "lerobot":
        return lerobot.write_lerobot(demos, out, sp.names, ct.names)
    if fmt == "minari":
        return minari_io.write_minari(demos, out, dataset_id or minari_io.dataset_id(
            lib.path or "library"), sp, ct)
    if fmt == "robomimic":
        return robomimic.write_robomimic(demos, out, controls=ct, state_names=sp.names)
    if fmt == "ogbench":
        return write_ogbench(demos, out)
    raise ValueError(f"unknown format {fmt!r}")


def write_ogbench(demos, path):
    """An OGBench-layout .npz: ``observations`` (T, D), ``actions`` (T, C) and
    ``terminals`` (1 on each episode's last stored state), as ``ogbench.utils`` reads."""
    if Path(path).exists():
        raise FileExistsError(f"{path}: a file is there already")
    X = np.vstack([d.states for d in demos]).astype(np.float32)
    U = np.vstack([d.controls for d in demos]).astype(np.float32)
    term = np.concatenate([np.eye(1, len(d), len(d) - 1)[0] for d in demos]).astype(np.float32)
    np.savez(path, observations=X, actions=U, terminals=term)
    return path


def _where(args, name):
    if args.store is None:
        return name
    from ..library.store_postgres import location
    return location(args.store, name)


def library_for(demos, where, task=None):
    """The library at ``where``, or a new one there for ``demos``: ``task``'s spaces and
    defaults, else spaces and a cell size from the data."""
    from ..cells import data_scale
    from ..library import KnowledgeLibrary
    from ..library.store import store_exists
    if store_exists(where):
        return KnowledgeLibrary.open(where)
    if task is not None:
        from .. import tasks
        t = tasks.get(task)
        space, controls = t.spaces()
        params = dict(t.library_defaults() if t.library_defaults else {})
    else:
        space, controls = spaces_of(demos)
        params = {"segment_points": 5}
    params.setdefault("segment_points", 5)
    from ..demonstrations import validated_all
    validated_all(demos, space, controls)  # before a new library's file exists
    if "cell_size" not in params:
        scale = data_scale(space, [d.states for d in demos], params["segment_points"])
        params["cell_size"] = max(scale, 1e-6)
    return KnowledgeLibrary(space, controls, path=where, allocation="cover", **params)


def spaces_of(demos):
    """State and control spaces for ``demos``: their names (or ``state_0``, ...), each
    range the data's own widened by 5 % each side (a constant column by 1)."""
    from ..space import StateSpace

    def box(arrays, names, prefix):
        A = np.vstack(arrays)
        lo, hi = A.min(0), A.max(0)
        pad = np.where(hi > lo, 0.05 * (hi - lo), 1.0)
        names = list(names or [f"{prefix}_{i}" for i in range(A.shape[1])])
        return StateSpace(names, lo - pad, hi + pad)
    d0 = demos[0]
    return (box([d.states for d in demos], d0.state_names, "state"),
            box([d.controls for d in demos], d0.control_names, "control"))


def _import(args):
    from ..demonstrations import DemonstrationError
    try:
        demos = read(args.format, args.path, getattr(args, "dataset_id", None))
    except DemonstrationError as e:
        raise SystemExit(f"import {args.format} {args.path}: {e}") from None
    if not demos:
        raise SystemExit(f"import {args.format} {args.path}: no episodes")
    try:
        lib = library_for(demos, _where(args, args.library), args.task)
    except DemonstrationError as e:
        raise SystemExit(f"import {args.format} {args.path}: {e}; no library was "
                         "made") from None
    try:
        before = lib.n_cells
        res = lib.add_many(demos)
    except DemonstrationError as e:
        raise SystemExit(f"import {args.format} {args.path}: {e}; the library is "
                         "unchanged") from None
    finally:
        lib.close()
    print(f"{args.library}: {len(res)} demonstrations from {args.path} ({args.format}), "
          f"{sum(len(d) for d in demos):,} frames, {lib.n_cells - before} new cells")
    return 0


def _export(args):
    from ..library import KnowledgeLibrary
    lib = KnowledgeLibrary.open(_where(args, args.library))
    try:
        demos = [lib.demonstration(s["id"]) for s in lib.demonstrations()]
        for d in demos:
            d.meta.pop("_id", None)
        if not demos:
            raise SystemExit(f"{args.library}: no demonstrations to export")
        write(args.format, demos, args.out, lib, getattr(args, "dataset_id", None))
    finally:
        lib.close()
    print(f"wrote {len(demos)} demonstrations of {args.library} to {args.out} ({args.format})")
    return 0
