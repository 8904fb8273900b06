"""Minari datasets, written and read through the ``minari`` package itself.

A dataset lives at ``ROOT/<namespace>/<name>-vN/data/`` (``metadata.json``,
``main_data.hdf5``) under a datasets root, the folder ``MINARI_DATASETS_PATH`` names; we
set it for the call and put it back, so a user's own setting is not touched. A
demonstration of N points is an episode of N - 1 steps: its N states are the episode's
observations (Minari's first observation is the start), its first N - 1 controls the
actions (control i is applied from t[i] to t[i + 1]). What Minari has no step for rides
in the episode's ``options``, which Minari keeps per episode: the mentor, task, outcome
and source, the last control and the timestamps (``crowdskill/t``), so that a
demonstration comes back exactly. Observation and action spaces are Boxes over the
task's state and control ranges. A dataset with other spaces (a Dict, images) is
refused with its space named.
"""
from __future__ import annotations

import json
import os
import re
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .demonstration import Demonstration, DemonstrationError, parsed_json

_ATTRS = ("mentor", "task", "outcome", "source")


@contextmanager
def _root(root):
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def dataset_id(name):
    """A Minari dataset id (``namespace/name-v0``) from a library's name."""
    stem = re.sub(r"[^a-z0-9]+", "-", Path(str(name)).stem.lower()).strip("-") or "library"
    return f"crowdskill/{stem}-v0"


def _box(space):
    import gymnasium as gym
    return gym.spaces.Box(space.low, space.high, (space.dim,), np.float64)


def write_minari(demos, root, dataset_id, space, controls):
    """Write ``demos`` as the Minari dataset ``dataset_id`` under the datasets root
    ``root``; ``space`` and ``controls`` (StateSpaces) give its Boxes. Returns the
    dataset's folder."""
    import warnings

    import minari
    from minari.data_collector import EpisodeBuffer
    buffers = []
    for i, d in enumerate(demos):
        n = len(d)
        if n < 2:
            raise DemonstrationError("t", f"episode {i}: a Minari episode needs two points")
        opts = {k: getattr(d, k) for k in _ATTRS}
        opts["crowdskill/last_control"] = json.dumps(d.controls[-1].tolist())
        opts["crowdskill/t"] = json.dumps(d.t.tolist())
        opts["crowdskill/meta"] = json.dumps(d.meta)
        term = np.zeros(n - 1, bool)
        term[-1] = d.outcome == "success"
        buffers.append(EpisodeBuffer(
            id=i, options=opts, observations=np.asarray(d.states, np.float64),
            actions=np.asarray(d.controls[:-1], np.float64),
            rewards=list(term.astype(float)), terminations=list(term),
            truncations=list(~term & (np.arange(n - 1) == n - 2))))
    with _root(root), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "no environment spec": there is none
        minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=_box(space), action_space=_box(controls),
            author="crowdskill", description="demonstrations from a crowdskill library")
    return Path(root) / dataset_id


def read_minari(root, dataset_id=None):
    """The episodes of the Minari dataset under the datasets root ``root`` (the only one
    there, or ``dataset_id``) as demonstrations (source "dataset" unless it says)."""
    import minari
    with _root(root):
        ids = sorted(minari.list_local_datasets())
        if dataset_id is None:
            if len(ids) != 1:
                raise DemonstrationError("dataset", f"{root}: {len(ids)} Minari datasets "
                                                    f"({', '.join(ids) or 'none'}); name one")
            dataset_id = ids[0]
        elif dataset_id not in ids:
            raise DemonstrationError("dataset", f"{root}: no Minari dataset {dataset_id!r}")
        try:
            ds = minari.load_dataset(dataset_id)
        except Exception as e:  # noqa: BLE001 - minari's errors for a bad folder are many
            raise DemonstrationError("dataset", f"{root}/{dataset_id}: unreadable "
                                                f"({type(e).__name__}: {e})") from None
        for what, sp in (("observation", ds.observation_space), ("action", ds.action_space)):
            if type(sp).__name__ != "Box" or len(sp.shape) != 1:
                raise DemonstrationError(f"{what}_space", f"{dataset_id}: {sp}; only a flat "
                                                          "Box is read")
        eps = list(ds.iterate_episodes())
        metas = list(ds.storage.get_episode_metadata([e.id for e in eps]))
    out = []
    for e, m in zip(eps, metas):
        X = np.asarray(e.observations, np.float64)
        A = np.asarray(e.actions, np.float64)
        if len(X) != len(A) + 1:
            raise DemonstrationError("observations", f"{dataset_id} episode {e.id}: "
                                     f"{len(X)} observations for {len(A)} actions")
        opts = m.get("options") or {}
        ours = opts.get("crowdskill") or {}  # Minari nests "crowdskill/x" as a dict
        where = f"{dataset_id} episode {e.id}"
        last = (np.asarray(parsed_json(ours["last_control"], "crowdskill/last_control",
                                       where, list), np.float64)
                if "last_control" in ours else np.zeros(A.shape[1]))
        t = (np.asarray(parsed_json(ours["t"], "crowdskill/t", where, list), np.float64)
             if "t" in ours else np.arange(len(X), dtype=np.float64))
        kw = {k: str(opts[k]) for k in _ATTRS if k in opts}
        kw.setdefault("source", "dataset")
        meta = parsed_json(ours["meta"], "crowdskill/meta", where, dict) if "meta" in ours else {}
        meta.setdefault("episode", int(e.id))
        out.append(Demonstration(t, X, np.vstack([A, last[None]]), meta=meta, **kw))
    return out
