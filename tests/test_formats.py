"""The dataset formats users have, read and written for real: LeRobot v3.0 (and v2.1
read), Minari through the ``minari`` package, robomimic HDF5, and OGBench's npz.

``lerobot`` itself is not installed: on Python 3.11 it stops at 0.4.4, which pulls torch
and about 110 packages. Our LeRobot files are checked instead with Hugging Face
``datasets`` under the declared features (a strict schema comparison: loading alone
casts silently) and with the invariants LeRobot's loader asserts. robomimic's package
needs torch too; its ``get_dataset_info`` checks are repeated here with h5py.
"""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from crowdskill.demonstrations import Demonstration, DemonstrationError
from crowdskill.demonstrations.lerobot import read_lerobot, write_lerobot
from crowdskill.demonstrations.minari_io import read_minari, write_minari
from crowdskill.demonstrations.robomimic import read_robomimic, write_robomimic
from crowdskill.envs.block import BlockEnv
from crowdskill.library import KnowledgeLibrary
from crowdskill.mentors.block import pd_mentor, record


def block_demos(n=6, seed=0):
    env = BlockEnv()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        d = record(env, pd_mentor(rng.uniform(0.2, 0.8), noise=0.3, rng=rng),
                   [rng.uniform(0.1, 0.9), 0.0], 40, mentor=f"m{i % 3}")
        d.outcome = "success" if i % 2 else "failure"
        out.append(d)
    return env, out


@pytest.fixture(scope="module")
def bottle():
    from crowdskill.envs.bottle import BottlePuzzleEnv
    from crowdskill.mentors.bottle import crowd_demonstrations
    env = BottlePuzzleEnv(frame="tool")
    return env, crowd_demonstrations(env, 3, seed=5)


def test_a_lerobot_dataset_we_write_loads_under_its_features(tmp_path):
    import datasets
    env, demos = block_demos()
    root = write_lerobot(demos, tmp_path / "ds", ["x", "v"], ["F"])
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == round(1 / env.dt)
    assert info["total_episodes"] == 6 and info["total_frames"] == sum(len(d) for d in demos)
    files = sorted(str(p) for p in (root / "data").glob("chunk-*/file-*.parquet"))
    f = info["features"]
    feats = datasets.Features({
        "observation.state": datasets.Sequence(datasets.Value("float32"),
                                               length=f["observation.state"]["shape"][0]),
        "action": datasets.Sequence(datasets.Value("float32"), length=f["action"]["shape"][0]),
        **{k: datasets.Value(f[k]["dtype"]) for k in ("timestamp", "frame_index",
                                                      "episode_index", "index", "task_index")}})
    ds = datasets.Dataset.from_parquet(files, features=feats)
    import pyarrow.parquet as pq
    assert pq.read_schema(files[0]).remove_metadata() == feats.arrow_schema
    # the loader's invariants: index is the row, episodes are ranges, frames count from 0
    assert ds["index"] == list(range(len(ds))) and len(ds) == info["total_frames"]
    eps = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    for row in eps.to_pylist():
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        assert set(ds["episode_index"][lo:hi]) == {row["episode_index"]}
        assert ds["frame_index"][lo:hi] == list(range(row["length"]))
    assert sorted(set(ds["episode_index"])) == list(range(info["total_episodes"]))
    import pandas as pd
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    assert tasks.iloc[0].name == demos[0].task and list(tasks["task_index"]) == [0]
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert np.allclose(stats["observation.state"]["max"],
                       np.vstack([d.states for d in demos]).astype(np.float32).max(0))


def test_an_irregular_demonstration_is_refused_by_name(tmp_path):
    _, demos = block_demos(3)
    demos[2].t[5:] += 0.013
    with pytest.raises(DemonstrationError, match="episode 2: frames not at a fixed"):
        write_lerobot(demos, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_a_lerobot_v21_dataset_is_read(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    root = tmp_path / "v21"
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta").mkdir()
    rng = np.random.default_rng(0)
    rows = []
    for e in range(2):
        n = 5
        S, A = rng.random((n, 3)).astype(np.float32), rng.random((n, 2)).astype(np.float32)
        pq.write_table(pa.table({
            "observation.state": pa.FixedSizeListArray.from_arrays(S.ravel(), 3),
            "action": pa.FixedSizeListArray.from_arrays(A.ravel(), 2),
            "timestamp": np.arange(n, dtype=np.float32) / 10, "frame_index": np.arange(n),
            "episode_index": np.full(n, e), "index": np.arange(n) + 5 * e,
            "task_index": np.zeros(n, np.int64)}),
            root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
        rows.append(S)
    (root / "meta" / "info.json").write_text(json.dumps({
        "codebase_version": "v2.1", "fps": 10, "total_episodes": 2,
        "features": {"observation.state": {"dtype": "float32", "shape": [3],
                                           "names": ["a", "b", "c"]},
                     "action": {"dtype": "float32", "shape": [2], "names": None}}}))
    (root / "meta" / "tasks.jsonl").write_text('{"task_index": 0, "task": "pick"}\n')
    (root / "meta" / "episodes.jsonl").write_text(
        '{"episode_index": 0, "tasks": ["pick"], "length": 5}\n'
        '{"episode_index": 1, "tasks": ["pick"], "length": 5}\n')
    demos = read_lerobot(root)
    assert len(demos) == 2 and demos[1].task == "pick" and demos[0].state_names == ["a", "b", "c"]
    np.testing.assert_array_equal(demos[1].states, rows[1].astype(np.float64))


def test_a_minari_dataset_we_write_is_loaded_by_minari(tmp_path):
    import minari
    env, demos = block_demos()
    write_minari(demos, tmp_path, "crowdskill/block-v0", env.state_space(), env.control_space())
    import os
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path)
    try:
        ds = minari.load_dataset("crowdskill/block-v0")
        assert ds.total_episodes == 6 and ds.total_steps == sum(len(d) - 1 for d in demos)
        e = next(iter(ds.iterate_episodes()))
        assert e.observations.shape == (len(demos[0]), 2) and e.actions.shape == (len(demos[0]) - 1, 1)
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    back = read_minari(tmp_path)
    assert [d.mentor for d in back] == [d.mentor for d in demos]
    assert [d.outcome for d in back] == [d.outcome for d in demos]


def test_a_robomimic_file_we_write_passes_get_dataset_info(tmp_path):
    env, demos = block_demos()
    path = write_robomimic(demos, tmp_path / "d.hdf5", controls=env.control_space())
    with h5py.File(path) as f:      # what robomimic's scripts/get_dataset_info.py checks
        data = f["data"]
        names = sorted(data.keys(), key=lambda k: int(k[5:]))
        assert data.attrs["total"] == sum(data[k].attrs["num_samples"] for k in names)
        env_args = json.loads(data.attrs["env_args"])
        assert {"env_name", "type", "env_kwargs"} <= set(env_args)
        for k in names:
            a = data[k]["actions"][()]
            assert a.min() >= -1 and a.max() <= 1       # the script refuses otherwise
            assert len(a) == data[k].attrs["num_samples"] == len(data[k]["obs/state"])
        masks = {m: [x.decode() for x in f["mask"][m][()]] for m in f["mask"]}
        assert sorted(masks["train"] + masks["valid"], key=lambda k: int(k[5:])) == names


@pytest.mark.parametrize("fmt", ["lerobot", "minari", "robomimic"])
def test_import_export_import_keeps_every_state_and_control(fmt, tmp_path, bottle):
    from crowdskill.jobs import dataset_cmds
    for name, (env, demos) in {"block": block_demos(), "bottle": bottle}.items():
        lib = KnowledgeLibrary(env.space if name == "bottle" else env.state_space(),
                               env.controls if name == "bottle" else env.control_space(),
                               cell_size=0.05, segment_points=5)
        lib.add_many(demos)
        first = [lib.demonstration(s["id"]) for s in lib.demonstrations()]
        out = tmp_path / f"{name}.{fmt}"
        dataset_cmds.write(fmt, first, out, lib, dataset_id=f"crowdskill/{name}-v0")
        once = dataset_cmds.read(fmt, out if fmt != "minari" else out)
        out2 = tmp_path / f"{name}-2.{fmt}"
        dataset_cmds.write(fmt, once, out2, lib, dataset_id=f"crowdskill/{name}-v0")
        twice = dataset_cmds.read(fmt, out2)
        assert len(twice) == len(demos)
        for a, b in zip(once, twice):
            assert a.states.tobytes() == b.states.tobytes(), (fmt, name)
            assert a.controls.tobytes() == b.controls.tobytes(), (fmt, name)
            assert (a.mentor, a.outcome, a.source) == (b.mentor, b.outcome, b.source)
        assert [d.mentor for d in once] == [d.mentor for d in demos]
        # the first import against what was written: float64 throughout but LeRobot's
        # float32 (its last bits) and robomimic's controls scaled into [-1, 1] and back
        tol = 1e-6 if fmt == "lerobot" else 1e-12
        for a, b in zip(first, once):
            for k in ("states", "controls", "t"):
                x, y = getattr(a, k), getattr(b, k)
                assert x.shape == y.shape and np.allclose(x, y, rtol=tol, atol=tol), (fmt, k)


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "crowdskill.cli", *map(str, argv)],
                          capture_output=True, text=True, timeout=300)


def test_the_command_line_imports_and_exports_and_refuses_bad_files(tmp_path):
    env, demos = block_demos()
    src = write_lerobot(demos, tmp_path / "ds", ["x", "v"], ["F"])
    lib = tmp_path / "lib.sqlite"
    r = _cli("import", "lerobot", src, "--library", lib)
    assert r.returncode == 0, r.stderr
    assert "6 demonstrations" in r.stdout
    for fmt, out in (("robomimic", tmp_path / "o.hdf5"), ("ogbench", tmp_path / "o.npz"),
                     ("minari", tmp_path / "mroot"), ("lerobot", tmp_path / "o-lerobot")):
        r = _cli("export", fmt, lib, out)
        assert r.returncode == 0, (fmt, r.stderr)
    from ogbench.utils import load_dataset
    d = load_dataset(str(tmp_path / "o.npz"))   # each episode's last state is a next one
    assert d["observations"].shape == (sum(len(x) - 1 for x in demos), 2)
    assert d["terminals"].sum() == len(demos)
    before = KnowledgeLibrary.open(lib)
    stats = before.stats()
    before.close()
    # bad input: each refused with its message, the library unchanged
    (tmp_path / "trunc").mkdir()
    import shutil
    shutil.copytree(src, tmp_path / "trunc" / "ds")
    part = next((tmp_path / "trunc" / "ds" / "data").glob("chunk-*/file-*.parquet"))
    part.write_bytes(part.read_bytes()[:200])
    (tmp_path / "noinfo").mkdir()
    shutil.copytree(src, tmp_path / "noinfo" / "ds")
    (tmp_path / "noinfo" / "ds" / "meta" / "info.json").unlink()
    shutil.copytree(src, tmp_path / "shape")
    info = json.loads((tmp_path / "shape" / "meta" / "info.json").read_text())
    info["features"]["observation.state"]["shape"] = [3]
    (tmp_path / "shape" / "meta" / "info.json").write_text(json.dumps(info))
    write_robomimic(demos, tmp_path / "bad.hdf5")
    with h5py.File(tmp_path / "bad.hdf5", "a") as f:
        del f["data/demo_3/actions"]
    shutil.copytree(src, tmp_path / "listinfo")
    (tmp_path / "listinfo" / "meta" / "info.json").write_text("[1, 2]")
    write_robomimic(demos, tmp_path / "badmeta.hdf5")
    with h5py.File(tmp_path / "badmeta.hdf5", "a") as f:
        f["data/demo_1"].attrs["crowdskill_meta"] = "{not json"
    for fmt, path, why in (("lerobot", tmp_path / "trunc" / "ds", "not a readable Parquet"),
                           ("lerobot", tmp_path / "noinfo" / "ds", "meta/info.json"),
                           ("lerobot", tmp_path / "shape", "disagree with the features"),
                           ("lerobot", tmp_path / "listinfo", "a JSON dict expected"),
                           ("robomimic", tmp_path / "bad.hdf5", "demo_3: missing"),
                           ("robomimic", tmp_path / "badmeta.hdf5", "demo_1: not JSON")):
        r = _cli("import", fmt, path, "--library", lib)
        assert r.returncode == 2 and why in r.stderr, (fmt, path, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr   # no traceback
    after = KnowledgeLibrary.open(lib)
    assert after.stats() == stats
    after.close()
    # a refused dataset leaves no new library behind
    shutil.copytree(src, tmp_path / "shape2")
    (tmp_path / "shape2" / "meta" / "info.json").write_text(json.dumps(info))
    r = _cli("import", "lerobot", tmp_path / "shape2", "--library", tmp_path / "new.sqlite")
    assert r.returncode == 2
    r = _cli("import", "lerobot", src, "--library", tmp_path / "new.sqlite", "--task", "bottle")
    assert r.returncode == 2 and "no library was made" in r.stderr, r.stderr  # 2-D, 12-D
    assert not list(tmp_path.glob("new.sqlite*"))
