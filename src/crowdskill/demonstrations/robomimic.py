"""robomimic's HDF5 dataset, written and read with h5py.

One file::

    data/                  attrs total (frames in all), env_args (JSON: env_name, type,
                           env_kwargs)
      demo_0/              attrs num_samples; a demonstration's mentor, task, outcome,
                           source, timestamps' start and crowdskill meta (JSON)
        actions  (N, C)    the controls, scaled into [-1, 1] by the control ranges given
                           (robomimic's tools refuse actions outside it); raw without ranges
        rewards  (N,)      1 on the last frame of a successful demonstration, else 0
        dones    (N,)      1 on the last frame
        states   (N, D)    the states, as recorded
        obs/state, next_obs/state  (N, D)
        timestamps (N,)    seconds (crowdskill's; robomimic ignores it)
    mask/train, mask/valid byte strings: the demos of each split

robomimic's ``get_dataset_info`` checks are reproduced in the tests with h5py alone (the
robomimic package needs torch).
"""
from __future__ import annotations

import json

import numpy as np

from .demonstration import Demonstration, DemonstrationError, parsed_json

_ATTRS = ("mentor", "task", "outcome", "source")


def _scale(U, controls):
    if controls is None:
        return U, None
    lo, hi = controls.low, controls.high
    return 2.0 * (U - lo) / (hi - lo) - 1.0, {"low": lo.tolist(), "high": hi.tolist()}


def write_robomimic(demos, path, controls=None, state_names=None, env_name="crowdskill",
                    valid_every=10):
    """Write ``demos`` to the robomimic HDF5 file ``path`` (not overwritten). With
    ``controls`` (a StateSpace) the actions are scaled into [-1, 1] and the ranges kept
    in ``env_args``, with the state's names; every ``valid_every``-th demonstration goes
    to the ``valid`` mask."""
    import h5py
    from pathlib import Path
    demos = list(demos)
    if Path(path).exists():
        raise FileExistsError(f"{path}: a file is there already")
    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["total"] = int(sum(len(d) for d in demos))
        ranges = None
        names = {"train": [], "valid": []}
        for i, d in enumerate(demos):
            e = g.create_group(f"demo_{i}")
            n = len(d)
            actions, ranges = _scale(d.controls, controls)
            e.attrs["num_samples"] = n
            for k in _ATTRS:
                e.attrs[k] = getattr(d, k)
            e.attrs["crowdskill_meta"] = json.dumps(d.meta)
            e.create_dataset("actions", data=actions)
            e.create_dataset("states", data=d.states)
            e.create_dataset("obs/state", data=d.states)
            e.create_dataset("next_obs/state", data=np.vstack([d.states[1:], d.states[-1:]]))
            last = np.zeros(n)
            last[-1] = 1.0
            e.create_dataset("rewards", data=last * (d.outcome == "success"))
            e.create_dataset("dones", data=last.astype(np.int64))
            e.create_dataset("timestamps", data=d.t)
            names["valid" if valid_every and i % valid_every == valid_every - 1
                  else "train"].append(f"demo_{i}")
        g.attrs["env_args"] = json.dumps({
            "env_name": env_name, "type": 2,
            "env_kwargs": {"crowdskill_action_range": ranges,
                           "state_names": list(state_names) if state_names else (
                               demos[0].state_names if demos else None)}})
        for k, v in names.items():
            f.create_dataset(f"mask/{k}", data=np.array(v, dtype="S"))
    return path


def read_robomimic(path):
    """The demos of robomimic HDF5 file ``path`` as demonstrations, in demo-number order.
    Actions scaled by :func:`write_robomimic` come back in their own units. A file
    without ``data``, or a demo without ``actions`` or states, raises
    DemonstrationError naming it."""
    import h5py
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DemonstrationError("data", f"{path}: not an HDF5 file ({e})") from None
    with f:
        if "data" not in f:
            raise DemonstrationError("data", f"{path}: no 'data' group")
        try:
            env = json.loads(f["data"].attrs.get("env_args", "{}"))
        except ValueError:
            env = {}
        ranges = (env.get("env_kwargs") or {}).get("crowdskill_action_range")
        names = (env.get("env_kwargs") or {}).get("state_names")
        keys = sorted(f["data"].keys(), key=lambda k: (int(k.split("_")[-1])
                                                       if k.split("_")[-1].isdigit() else -1, k))
        out = []
        for k in keys:
            e = f["data"][k]
            where = f"{path}:data/{k}"
            if "actions" not in e:
                raise DemonstrationError("actions", f"{where}: missing")
            X = e["states"][()] if "states" in e else (
                e["obs/state"][()] if "obs/state" in e else _flat_obs(e, where))
            U = np.asarray(e["actions"][()], np.float64)
            if ranges:
                lo, hi = np.asarray(ranges["low"]), np.asarray(ranges["high"])
                U = lo + (U + 1.0) * (hi - lo) / 2.0
            n = len(U)
            if len(X) != n:
                raise DemonstrationError("states", f"{where}: {len(X)} states for {n} actions")
            t = e["timestamps"][()] if "timestamps" in e else np.arange(n, dtype=float)
            kw = {a: _text(e.attrs[a]) for a in _ATTRS if a in e.attrs}
            kw.setdefault("source", "dataset")
            meta = (parsed_json(_text(e.attrs["crowdskill_meta"]), "crowdskill_meta", where, dict)
                    if "crowdskill_meta" in e.attrs else {})
            meta.setdefault("demo", k)
            out.append(Demonstration(t, X, U, state_names=names, meta=meta, **kw))
    return out


def _flat_obs(e, where):
    """A demo's observations side by side (``obs/<key>`` in key order), for files with
    no ``states``."""
    if "obs" not in e or not len(e["obs"]):
        raise DemonstrationError("states", f"{where}: neither 'states' nor 'obs/...'")
    return np.hstack([np.asarray(e["obs"][k][()], np.float64).reshape(len(e["obs"][k]), -1)
                      for k in sorted(e["obs"].keys())])


def _text(v):
    return v.decode() if isinstance(v, bytes) else str(v)
