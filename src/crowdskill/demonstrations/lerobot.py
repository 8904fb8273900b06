"""LeRobot datasets (v3.0 written and read; v2.1 read), with pyarrow and pandas only.

A LeRobot v3.0 dataset is a folder::

    ROOT/
      meta/info.json                         codebase_version "v3.0", fps, features, totals
      meta/tasks.parquet                     the task strings (pandas index) -> task_index
      meta/stats.json                        per feature min, max, mean, std, count
      meta/episodes/chunk-000/file-000.parquet   one row per episode: its frames' range
      data/chunk-000/file-000.parquet        one row per frame, many episodes a file

Frames are ``observation.state`` and ``action`` (fixed-size float32 lists, with the
state's and the controls' names in ``features``), ``timestamp`` (s), ``frame_index``,
``episode_index``, the global ``index`` and ``task_index``. LeRobot assumes frames at a
fixed ``fps``: a demonstration sampled otherwise is refused with the episode named (no
resampling: it would invent states nobody measured). A demonstration's mentor, outcome
and source, which LeRobot has no place for, ride in the episodes table as
``crowdskill/mentor``, ``crowdskill/outcome``, ``crowdskill/source`` and
``crowdskill/meta`` (JSON) columns, which LeRobot's loader leaves alone; its task is the
episode's task string. A v2.1 dataset (one Parquet an episode, ``meta/*.jsonl``) is read
too.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .demonstration import Demonstration, DemonstrationError, parsed_json

VERSION = "v3.0"
CHUNKS_SIZE = 1000           # files a chunk folder holds (LeRobot's default)
DATA_FILE_MB = 100           # a data file's size before the next one (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
OURS = ("mentor", "outcome", "source")


TOLERANCE_S = 1e-4   # how far a frame may lie from i / fps: LeRobot's own tolerance_s


def fps_of(demos, tolerance_s=TOLERANCE_S):
    """The one frame rate of ``demos`` (Hz, an integer), or a DemonstrationError naming the
    first episode sampled otherwise (a frame farther than ``tolerance_s`` from
    ``t0 + i / fps``, or another rate)."""
    rate = None
    for i, d in enumerate(demos):
        dt = np.diff(d.t)
        r = int(round(1.0 / np.median(dt))) if len(dt) else 0
        if r < 1 or np.abs(d.t - d.t[0] - np.arange(len(d)) / r).max() > tolerance_s:
            raise DemonstrationError("t", f"episode {i}: frames not at a fixed, whole "
                                          "number of frames a second; LeRobot assumes one "
                                          "fps for the whole dataset")
        if rate is None:
            rate = r
        elif r != rate:
            raise DemonstrationError("t", f"episode {i}: {r} frames a second, the others "
                                          f"{rate}: LeRobot has one fps a dataset")
    return rate


def _features(state_names, control_names):
    D, C = len(state_names), len(control_names)
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}
    return {"observation.state": {"dtype": "float32", "shape": [D], "names": list(state_names)},
            "action": {"dtype": "float32", "shape": [C], "names": list(control_names)},
            "timestamp": scalar("float32"), "frame_index": scalar("int64"),
            "episode_index": scalar("int64"), "index": scalar("int64"),
            "task_index": scalar("int64")}


def write_lerobot(demos, root, state_names=None, control_names=None, robot_type="unknown",
                  fps=None):
    """Write ``demos`` as a LeRobot v3.0 dataset in the folder ``root`` (made; it must
    not hold a dataset already). Names default to the demonstrations' own, else
    ``state_0``, ... Returns ``root``."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    demos = list(demos)
    if not demos:
        raise ValueError("no demonstrations to write")
    root = Path(root)
    if (root / "meta" / "info.json").exists():
        raise FileExistsError(f"{root}: a LeRobot dataset is there already")
    fps = fps or fps_of(demos)
    D, C = demos[0].states.shape[1], demos[0].controls.shape[1]
    state_names = list(state_names or demos[0].state_names or [f"state_{i}" for i in range(D)])
    control_names = list(control_names or demos[0].control_names
                         or [f"control_{i}" for i in range(C)])
    tasks = sorted({d.task for d in demos})
    task_of = {t: i for i, t in enumerate(tasks)}
    # whole episodes a file, a new file once one holds DATA_FILE_MB (uncompressed)
    per_file = max(1, int(DATA_FILE_MB * 2 ** 20 // (4 * (D + C + 1) + 8 * 4)))
    S, U, T, F, E, I, K = [], [], [], [], [], [], []
    episodes, start, file_index, in_file, files = [], 0, 0, 0, [[0, 0]]
    for e, d in enumerate(demos):
        if d.states.shape[1] != D or d.controls.shape[1] != C:
            raise DemonstrationError("states", f"episode {e}: {d.states.shape[1]} states and "
                                               f"{d.controls.shape[1]} controls, episode 0 "
                                               f"{D} and {C}")
        n = len(d)
        S.append(d.states.astype(np.float32))
        U.append(d.controls.astype(np.float32))
        T.append((np.arange(n) / fps).astype(np.float32))
        F.append(np.arange(n))
        E.append(np.full(n, e))
        I.append(np.arange(start, start + n))
        K.append(np.full(n, task_of[d.task]))
        if in_file and in_file + n > per_file:
            file_index, in_file = file_index + 1, 0
            files.append([start, start])
        in_file += n
        files[-1][1] = start + n
        episodes.append({"episode_index": e, "tasks": [d.task], "length": n,
                         "data/chunk_index": file_index // CHUNKS_SIZE,
                         "data/file_index": file_index % CHUNKS_SIZE,
                         "dataset_from_index": start, "dataset_to_index": start + n,
                         "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                         **{f"crowdskill/{k}": getattr(d, k) for k in OURS},
                         "crowdskill/meta": json.dumps(d.meta)})
        start += n
    S, U, T, F, E, I, K = (np.concatenate(a) for a in (S, U, T, F, E, I, K))
    total = len(T)
    for fi, (lo, hi) in enumerate(files):
        sl = slice(lo, hi)
        path = root / DATA_PATH.format(chunk_index=fi // CHUNKS_SIZE,
                                       file_index=fi % CHUNKS_SIZE)
        path.parent.mkdir(parents=True, exist_ok=True)
        table = pa.table({
            "observation.state": pa.FixedSizeListArray.from_arrays(S[sl].ravel(), D),
            "action": pa.FixedSizeListArray.from_arrays(U[sl].ravel(), C),
            "timestamp": T[sl], "frame_index": F[sl].astype(np.int64),
            "episode_index": E[sl].astype(np.int64), "index": I[sl].astype(np.int64),
            "task_index": K[sl].astype(np.int64)})
        pq.write_table(table, path)
    ep_path = root / EPISODES_PATH
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episodes), ep_path)
    pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)},
                 index=pd.Index(tasks, name="task")).to_parquet(root / "meta" / "tasks.parquet")
    stats = {k: _stats(a) for k, a in (("observation.state", S), ("action", U),
                                       ("timestamp", T[:, None]))}
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=1))
    info = {"codebase_version": VERSION, "robot_type": robot_type,
            "total_episodes": len(demos), "total_frames": total, "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": 200, "fps": int(fps),
            "splits": {"train": f"0:{len(demos)}"}, "data_path": DATA_PATH,
            "video_path": None, "features": _features(state_names, control_names)}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return root


def _stats(a):
    a = np.asarray(a, np.float64)
    return {"min": a.min(0).tolist(), "max": a.max(0).tolist(), "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(), "count": [int(len(a))]}


def read_lerobot(root):
    """The episodes of the LeRobot dataset in ``root`` (v3.0 or v2.1) as demonstrations
    (source "dataset" unless the dataset says; the state's and controls' names from its
    ``features``). A malformed dataset raises DemonstrationError naming the file and
    what is wrong."""
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise DemonstrationError("meta/info.json", f"missing from {root}: not a LeRobot dataset")
    info = parsed_json(info_path.read_text(), "meta/info.json", info_path, dict)
    try:
        feats = info["features"]
        version = info["codebase_version"]
        if not isinstance(feats, dict):
            raise ValueError("features is not an object")
    except (ValueError, KeyError) as e:
        raise DemonstrationError("meta/info.json", f"{info_path}: unreadable ({e})") from None
    for k in ("observation.state", "action"):
        if k not in feats or len(feats[k].get("shape", [])) != 1:
            raise DemonstrationError(k, f"{info_path}: features need {k!r} with shape [n]")
    if version == "v3.0":
        frames, episodes, tasks = _v30(root)
    elif version == "v2.1":
        frames, episodes, tasks = _v21(root)
    else:
        raise DemonstrationError("meta/info.json", f"{info_path}: codebase_version "
                                                   f"{version!r}, not v3.0 or v2.1")
    D, C = feats["observation.state"]["shape"][0], feats["action"]["shape"][0]
    names = lambda k: feats[k].get("names") if isinstance(feats[k].get("names"), list) else None
    out = []
    for e, rows in frames.items():
        S = np.asarray(rows["observation.state"], np.float64)
        U = np.asarray(rows["action"], np.float64)
        where = f"episode {e} in {root}"
        if S.ndim != 2 or S.shape[1] != D or U.ndim != 2 or U.shape[1] != C:
            raise DemonstrationError("observation.state" if S.shape[-1:] != (D,) else "action",
                                     f"{where}: shapes {S.shape} and {U.shape} disagree with "
                                     f"the features' ({D},) and ({C},)")
        ep = episodes.get(e, {})
        task = tasks.get(int(rows["task_index"][0]), "") if "task_index" in rows else ""
        kw = {k: ep[f"crowdskill/{k}"] for k in OURS if ep.get(f"crowdskill/{k}") is not None}
        kw.setdefault("source", "dataset")
        meta = (parsed_json(ep["crowdskill/meta"], "crowdskill/meta", where, dict)
                if ep.get("crowdskill/meta") else {})
        meta.setdefault("episode_index", int(e))
        out.append(Demonstration(np.asarray(rows["timestamp"], np.float64).ravel(), S, U,
                                 task=task, state_names=names("observation.state"),
                                 control_names=names("action"), meta=meta, **kw))
    if len(out) != info.get("total_episodes", len(out)):
        raise DemonstrationError("total_episodes", f"{info_path}: says "
                                 f"{info['total_episodes']}, the data hold {len(out)}")
    return out


def _table(path, columns=None):
    import pyarrow.parquet as pq
    try:
        return pq.read_table(path, columns=columns)
    except Exception as e:  # noqa: BLE001 - pyarrow's errors for a bad file are many
        raise DemonstrationError(Path(path).name, f"{path}: not a readable Parquet file "
                                                  f"({type(e).__name__}: {e})") from None


FRAME_COLUMNS = ("observation.state", "action", "timestamp", "frame_index", "episode_index",
                 "task_index")


def _frames(files):
    """Frames of the data files by episode, in frame order: ``{episode: {column: rows}}``."""
    out = {}
    for f in files:
        t = _table(f)
        missing = [c for c in FRAME_COLUMNS if c not in t.column_names]
        if missing:
            raise DemonstrationError(missing[0], f"{f}: column missing")
        cols = {c: t.column(c).to_numpy(zero_copy_only=False) if c not in
                ("observation.state", "action") else np.asarray(t.column(c).to_pylist(),
                                                                 dtype=np.float64)
                for c in FRAME_COLUMNS}
        for e in np.unique(cols["episode_index"]):
            m = cols["episode_index"] == e
            order = np.argsort(cols["frame_index"][m], kind="stable")
            part = {c: v[m][order] for c, v in cols.items()}
            if int(e) in out:  # an episode across two files
                out[int(e)] = {c: np.concatenate([out[int(e)][c], part[c]]) for c in part}
            else:
                out[int(e)] = part
    return out


def _v30(root):
    import pandas as pd
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DemonstrationError("data", f"{root}/data: no chunk-*/file-*.parquet files")
    eps = {}
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        for row in _table(f).to_pylist():
            eps[int(row["episode_index"])] = row
    tasks = {}
    tp = root / "meta" / "tasks.parquet"
    if tp.exists():
        try:
            df = pd.read_parquet(tp)
        except Exception as e:  # noqa: BLE001
            raise DemonstrationError("meta/tasks.parquet", f"{tp}: unreadable ({e})") from None
        tasks = {int(i): str(name) for name, i in zip(df.index, df["task_index"])}
    return _frames(files), eps, tasks


def _v21(root):
    files = sorted((root / "data").glob("chunk-*/episode_*.parquet"))
    if not files:
        raise DemonstrationError("data", f"{root}/data: no chunk-*/episode_*.parquet files")
    def read(name):
        path = root / "meta" / name
        if not path.exists():
            return []
        return [parsed_json(x, f"meta/{name}", f"{path} line {k + 1}", dict)
                for k, x in enumerate(path.read_text().splitlines()) if x.strip()]
    eps = {int(r["episode_index"]): r for r in read("episodes.jsonl")}
    tasks = {int(r["task_index"]): str(r["task"]) for r in read("tasks.jsonl")}
    return _frames(files), eps, tasks
