"""One demonstration and its validation."""
from __future__ import annotations

import json

from dataclasses import dataclass, field

import numpy as np

SOURCES = ("human", "self-practice", "scripted", "dataset")
MAX_META_DEPTH = 32   # metadata is notes, not a tree: deeper would only hurt the parsers
OUTCOMES = ("success", "failure", "unknown")


class DemonstrationError(ValueError):
    """A demonstration was rejected. ``field`` names the offending field and ``row``
    the first offending data point (or None)."""

    def __init__(self, field, message, row=None):
        self.field = field
        self.row = row
        self.message = message
        where = f" (row {row})" if row is not None else ""
        super().__init__(f"{field}{where}: {message}")



def parsed_json(text, field, where, kind=None):
    """``text`` parsed as JSON (of type ``kind`` when given), or a DemonstrationError
    naming ``field`` and ``where``: a dataset's metadata is input like any other."""
    try:
        value = json.loads(text)
    except (TypeError, ValueError) as e:
        raise DemonstrationError(field, f"{where}: not JSON ({e})") from None
    if kind is not None and not isinstance(value, kind):
        raise DemonstrationError(field, f"{where}: a JSON {kind.__name__} expected, "
                                        f"not {type(value).__name__}")
    return value

@dataclass
class Demonstration:
    """A timed sequence of (state, control) points from one mentor.

    Attributes
    ----------
    t : (N,) float64, seconds, strictly increasing
    states : (N, D) float64, in the units of the state space
    controls : (N, C) float64; control i is applied from t[i] until t[i + 1]
    mentor, task : str
    source : one of ``SOURCES``
    outcome : one of ``OUTCOMES``
    state_names, control_names : optional lists naming the columns; when given they
        must match the library's spaces (columns are reordered to them).
    meta : free JSON-serialisable metadata
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    mentor: str = "anonymous"
    task: str = ""
    source: str = "human"
    outcome: str = "unknown"
    state_names: list | None = None
    control_names: list | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = _array("t", self.t, 1)
        self.states = _array("states", self.states, 2)
        self.controls = _array("controls", self.controls, 2)

    def __len__(self):
        return int(self.t.shape[0])

    @property
    def duration(self):
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0

    def validated(self, space, control_space):
        """A copy checked against the library's state and control spaces, columns in the
        spaces' order; raises :class:`DemonstrationError` naming the field and row."""
        for name, val, allowed in (("source", self.source, SOURCES),
                                   ("outcome", self.outcome, OUTCOMES)):
            if val not in allowed:
                raise DemonstrationError(name, f"must be one of {', '.join(allowed)}, got {val!r}")
        for name in ("mentor", "task"):
            if not isinstance(getattr(self, name), str):
                raise DemonstrationError(name, "must be a string")
        if not isinstance(self.meta, dict):
            raise DemonstrationError("meta", "must be a JSON object")
        if _depth(self.meta) > MAX_META_DEPTH:
            raise DemonstrationError("meta", f"nested deeper than {MAX_META_DEPTH} levels")
        N = len(self)
        if N == 0:
            raise DemonstrationError("t", "a demonstration needs data points; it is empty")
        if N == 1:
            raise DemonstrationError("t", "a demonstration needs at least two data points")
        states = _reorder("states", self.states, self.state_names, space.names)
        controls = _reorder("controls", self.controls, self.control_names,
                            control_space.names)
        for name, arr, width in (("states", states, space.dim),
                                 ("controls", controls, control_space.dim)):
            if arr.shape[1] != width:
                raise DemonstrationError(name, f"must have {width} columns, got {arr.shape[1]}")
            if arr.shape[0] != N:
                raise DemonstrationError(name, f"must have {N} rows (one per timestamp), "
                                               f"got {arr.shape[0]}")
        for name, arr in (("t", self.t[:, None]), ("states", states), ("controls", controls)):
            bad = ~np.isfinite(arr)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise DemonstrationError(name, f"value {arr[r, c]} is not finite"
                                               + (f" (column {c})" if name != "t" else ""), int(r))
        dt = np.diff(self.t)
        if (dt <= 0).any():
            r = int(np.argmax(dt <= 0)) + 1
            raise DemonstrationError("t", f"timestamps must strictly increase "
                                          f"({self.t[r - 1]} then {self.t[r]})", r)
        out = space.out_of_range(states)
        if out.any():
            r, c = np.argwhere(out)[0]
            frac = space.tolerances[c]
            tol = frac * space.span[c]
            raise DemonstrationError(
                "states", f"{space.names[c]} = {states[r, c]:g} is outside its accepted range "
                          f"[{space.low[c] - tol:g}, {space.high[c] + tol:g}] (the range "
                          f"[{space.low[c]:g}, {space.high[c]:g}] widened by the tolerance, "
                          f"{frac:g} of the span)", int(r))
        return Demonstration(self.t.copy(), space.wrap(states), controls.copy(), self.mentor,
                             self.task, self.source, self.outcome, None, None, dict(self.meta))

    def to_dict(self):
        return {"t": self.t.tolist(), "states": self.states.tolist(),
                "controls": self.controls.tolist(), "mentor": self.mentor, "task": self.task,
                "source": self.source, "outcome": self.outcome,
                "state_names": self.state_names, "control_names": self.control_names,
                "meta": self.meta}

    @classmethod
    def from_dict(cls, d):
        if not isinstance(d, dict):
            raise DemonstrationError("demonstration", "must be a JSON object")
        for k in ("t", "states", "controls"):
            if k not in d:
                raise DemonstrationError(k, "is missing")
        known = {"t", "states", "controls", "mentor", "task", "source", "outcome",
                 "state_names", "control_names", "meta"}
        extra = set(d) - known
        if extra:
            raise DemonstrationError(sorted(extra)[0], "is not a demonstration field")
        if _depth(d.get("meta")) > MAX_META_DEPTH:  # before anything recurses on it
            raise DemonstrationError("meta", f"nested deeper than {MAX_META_DEPTH} levels")
        return cls(**d)


def _array(name, value, ndim):
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DemonstrationError(name, f"must be an array of numbers ({e})") from None
    if ndim == 2 and a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 0)
    if a.ndim != ndim:
        raise DemonstrationError(name, f"must be a {ndim}-D array, got {a.ndim}-D")
    return a


def _depth(value):
    """How deeply lists and dicts nest in ``value`` (no recursion: a hostile one is deep)."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (list, tuple, dict)):
            deepest = max(deepest, d)
            if deepest > MAX_META_DEPTH:
                return deepest
            todo.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def _reorder(name, arr, given, expected):
    if given is None:
        return arr
    if not isinstance(given, (list, tuple)) or not all(isinstance(g, str) for g in given):
        raise DemonstrationError(f"{name[:-1]}_names", f"must be a list of names, not "
                                                      f"{type(given).__name__}")
    given = list(given)
    unknown = [g for g in given if g not in expected]
    if unknown:
        raise DemonstrationError(f"{name[:-1]}_names", f"unknown dimension {unknown[0]!r}; "
                                                      f"expected {expected}")
    missing = [e for e in expected if e not in given]
    if missing or len(given) != len(expected):
        raise DemonstrationError(f"{name[:-1]}_names", f"must name each of {expected} once")
    if arr.shape[1] != len(given):
        raise DemonstrationError(name, f"must have {len(given)} columns, got {arr.shape[1]}")
    return arr[:, [given.index(e) for e in expected]]


def validated_all(demos, space, control_space):
    """Every demonstration of ``demos`` checked (:meth:`Demonstration.validated`) before
    any is used; the first malformed one raises with its index, field and row."""
    out = []
    for i, d in enumerate(demos):
        try:
            out.append(d.validated(space, control_space))
        except DemonstrationError as e:
            raise DemonstrationError(e.field, f"{e.message} (demonstration {i})",
                                     e.row) from None
    return out
