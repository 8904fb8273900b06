"""Where a result came from: the commit and whether the code differed from it, the
command line, the seeds by role, package versions and wall time."""
from __future__ import annotations

import ast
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
# always part of a run's code: the pinned dependencies
BUILD_FILES = ("pyproject.toml",)


def _git(*args):
    root = Path(__file__).resolve().parents[3]
    try:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def imported_code(entry=None):
    """The files of this checkout's code that a run imported, repository-relative, plus
    ``BUILD_FILES``: the code a result depends on, so that a change elsewhere (the
    service, say) does not make a bottle result stale. ``entry``: the module that runs
    the job; its code is what it imports, transitively (every import statement, at the
    top or in a function), among the modules this process loaded: not every command's
    module that the command line's parser loaded. A file loaded by path (an example
    task) always counts. Without an entry in the package (a script): every module
    loaded. None outside a checkout."""
    root = Path(__file__).resolve().parents[3]
    if not (root / ".git").exists():
        return None
    loaded = {}
    for name, m in list(sys.modules.items()):
        f = getattr(m, "__file__", None)
        if not f:
            continue
        try:
            rel = Path(f).resolve().relative_to(root)
        except ValueError:
            continue
        if rel.parts and rel.parts[0] in CODE_PATHS:
            loaded[name] = rel
    names = set(loaded)
    if entry in loaded:
        names = {n for n, rel in loaded.items() if rel.parts[0] != "src"}
        todo = [entry]
        while todo:
            n = todo.pop()
            if n in names:
                continue
            names.add(n)
            todo.extend(_imports(n, root / loaded[n], loaded))
    return sorted(set(BUILD_FILES) | {loaded[n].as_posix() for n in names})


def _imports(name, path, loaded):
    """The loaded modules that module ``name`` (source ``path``) imports, and the packages
    above it (importing a.b runs a/__init__)."""
    package = getattr(sys.modules.get(name), "__package__", None) or name.rpartition(".")[0]
    out = [name.rsplit(".", k)[0] for k in range(1, name.count(".") + 1)]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{up}.{base}" if base else up
            out += [base, *(f"{base}.{a.name}" for a in node.names)]
    return [n for n in out if n in loaded]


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
        # the job's module (the one that starts a Provenance): its imports are its code
        self.entry = sys._getframe(1).f_globals.get("__name__")

    def same_code_as(self, commit, paths=None):
        """True if ``commit``'s files equal this clean checkout's: those of ``paths``
        (a result's own ``code``, :func:`imported_code`; a file it imported that is
        gone counts as changed), or everything under ``CODE_PATHS``."""
        if self.dirty or not commit or self.commit == "unknown":
            return False
        if commit == self.commit:
            return True
        root = Path(__file__).resolve().parents[3]
        try:
            r = subprocess.run(["git", "-C", str(root), "diff", "--quiet", commit, self.commit,
                                "--", *(paths or CODE_PATHS)], capture_output=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return False
        return r.returncode == 0

    def to_dict(self):
        """What a result file records; ``code``: the files the run imported (when the
        result is written, so every module it used is loaded)."""
        return {"commit": self.commit, "dirty": self.dirty, "argv": self.argv,
                "versions": self.versions, "seeds": self.seeds, "code": imported_code(self.entry),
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
