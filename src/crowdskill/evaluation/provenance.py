"""Where a result came from: the commit and whether the code differed from it, the
command line, the seeds by role, package versions and wall time."""
from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

PACKAGES = ("crowdskill", "numpy", "numba", "scipy", "scikit-learn", "mujoco", "gymnasium",
            "hnswlib", "faiss-cpu", "fastapi")
# the code that makes a result: a change here makes the result "dirty" (examples/: the
# Gym example tasks that `eval gym --task examples/...:task` runs)
CODE_PATHS = ("src", "examples", "pyproject.toml", "Makefile")


def _git(*args):
    root = Path(__file__).resolve().parents[3]
    try:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def versions():
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pass
    return out


class Provenance:
    """Started when a job starts; ``to_dict()`` when its result is written.

    ``dirty`` is True when the files under ``CODE_PATHS`` differ from the commit (results
    and docs written by the job itself do not count). ``same_code_as(commit)`` says whether
    another result's commit ran this code: commits that only add results or docs do.
    """

    def __init__(self, argv=None, seeds=None):
        self.t0 = time.time()
        self.argv = list(sys.argv if argv is None else argv)
        self.seeds = dict(seeds or {})
        self.commit = _git("rev-parse", "HEAD") or "unknown"
        status = _git("status", "--porcelain", "--untracked-files=all", "--", *CODE_PATHS)
        self.dirty = True if status is None else bool(status)
        self.versions = versions()

    def same_code_as(self, commit):
        """True if ``commit``'s files under ``CODE_PATHS`` equal this clean checkout's."""
        if self.dirty or not commit or self.commit == "unknown":
            return False
        if commit == self.commit:
            return True
        root = Path(__file__).resolve().parents[3]
        try:
            r = subprocess.run(["git", "-C", str(root), "diff", "--quiet", commit, self.commit,
                                "--", *CODE_PATHS], capture_output=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return False
        return r.returncode == 0

    def to_dict(self):
        return {"commit": self.commit, "dirty": self.dirty, "argv": self.argv,
                "versions": self.versions, "seeds": self.seeds,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.t0)),
                "wall_s": round(time.time() - self.t0, 1)}


def write_result(path, report, prov):
    """Write ``report`` with its ``provenance`` to ``path`` as JSON (atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = {"provenance": prov.to_dict(), **{k: v for k, v in report.items() if k != "provenance"}}
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)
    return out
