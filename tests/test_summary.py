"""benchmarks/summary.py: a result set is of HEAD's clean code, and says so when it is not."""
import importlib.util
import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("summary", ROOT / "benchmarks" / "summary.py")
summary = importlib.util.module_from_spec(spec)
spec.loader.exec_module(summary)


def _git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=True).stdout.strip()


def _write(folder, name, commit, dirty=False, **body):
    (folder / name).write_text(json.dumps({"provenance": {"commit": commit, "dirty": dirty,
                                                          "wall_s": 12.0}, **body}))


def _same_code_ancestor(head):
    """The newest commit before HEAD with HEAD's code (CODE_PATHS), by git's own diff."""
    from crowdskill.evaluation.provenance import CODE_PATHS
    for c in _git("rev-list", "--max-count=200", "HEAD").split()[1:]:
        if subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", c, head, "--",
                           *CODE_PATHS]).returncode == 0:
            return c
    return None


GYM = {"methods": {"crowdskill": {"successes": 7, "starts": 50},
                   "bc": {"successes": 9, "starts": 50}}}


def test_one_clean_commit_passes_and_reads_the_headline(tmp_path):
    head = _git("rev-parse", "HEAD")
    _write(tmp_path, "gym-X-noisy.json", head, **GYM)
    _write(tmp_path, "control.json", head, cells=10, resynth_p99_ms=3.5)
    text, commits, bad = summary.summarize(tmp_path)
    assert commits == {head} and not bad
    assert "crowdskill 7/50, bc 9/50" in text and "resynth_p99_ms 3.5" in text
    assert "2 files from 1 commit(s), all of HEAD's code" in text
    assert summary.main([str(tmp_path)]) == 0


def test_other_code_a_dirty_file_or_no_provenance_fail(tmp_path):
    head = _git("rev-parse", "HEAD")
    old = "0" * 40  # a commit this clone does not hold: its code cannot be HEAD's
    _write(tmp_path, "gym-A.json", head, **GYM)
    _write(tmp_path, "gym-B.json", old, **GYM)
    text, commits, _ = summary.summarize(tmp_path)
    assert len(commits) == 2 and summary.main([str(tmp_path)]) == 1
    row = next(line for line in text.splitlines() if line.startswith("| gym-B.json"))
    assert row.endswith("| no |")  # its code is not HEAD's
    (tmp_path / "gym-B.json").unlink()
    _write(tmp_path, "gym-C.json", head, dirty=True, **GYM)
    assert summary.main([str(tmp_path)]) == 1
    (tmp_path / "gym-C.json").unlink()
    (tmp_path / "plain.json").write_text("{}")
    assert summary.main([str(tmp_path)]) == 1
    (tmp_path / "plain.json").unlink()
    assert summary.main([str(tmp_path)]) == 0
    # a set written over several commits passes when each ran HEAD's code (item 10's
    # rule): an older commit of this history whose code is HEAD's (results or docs only)
    older = _same_code_ancestor(head)
    if older is None:
        pytest.skip("no older commit with HEAD's code in this clone's history")
    _write(tmp_path, "gym-B.json", older, **GYM)
    assert summary.main([str(tmp_path)]) == 0


def test_the_bottle_table_has_a_row_per_crowd(tmp_path):
    crowd = {"seed": 10000, "demos": 50, "demo_failures": 45, "cells": 824, "starts": 50,
             "successes": 17, "start_families": [{"successes": 17}, {"successes": 12}],
             "self_practice": [17, 18, 22], "baselines": {"bc": {"successes": 3}}}
    d = {"crowds": [crowd, {**crowd, "seed": 10001, "successes": 9, "self_practice": [9],
                            "start_families": [{"successes": 9}, {"successes": 4}]}],
         "sweep": [{"crowd": 10000, "factor": 0.8, "successes": 27},
                   {"crowd": 10000, "factor": 1.0, "successes": 17}]}
    rows = summary.bottle_table(d).splitlines()
    assert "cell size x0.8 / 1" in rows[0] and rows[0].endswith("| bc |")
    assert rows[2] == "| 10000 (45 of 50) | 824 | 17 / 12 of 50 | 18, 22 | 27 / 17 | 3 |"
    assert rows[3] == "| 10001 (45 of 50) | 824 | 9 / 4 of 50 |  |  | 3 |"


def test_a_tuning_file_that_kept_another_runs_dataset_is_not_heads(tmp_path):
    """A tuning writes its file dataset by dataset and keeps the datasets it was not
    given: a dataset's record from other code makes the file stale, whatever its
    top-level stamp (the rule regenerate.sh uses too)."""
    head = _git("rev-parse", "HEAD")
    rec = {"a": {"commit": head, "dirty": False}, "b": {"commit": "0" * 40, "dirty": False}}
    _write(tmp_path, "x-tuning.json", head, chosen={}, record=rec)
    assert summary.main([str(tmp_path)]) == 1
    rec["b"]["commit"] = head
    _write(tmp_path, "x-tuning.json", head, chosen={}, record=rec)
    assert summary.main([str(tmp_path)]) == 0


def test_the_fast_set_is_compared_with_the_full_files(tmp_path):
    """A fast rerun's rate, on other seeds (tuning seeds outside the splits), pooled over
    its crowds, is told apart from the full file's at 95 % or not; a timing is flagged
    beyond 25 %."""
    full, fast = tmp_path / "full", tmp_path / "fast"
    full.mkdir(), fast.mkdir()
    crowd = lambda s, k, n: {"seed": s, "start_families": [
        {"name": "beneath", "successes": k, "starts": n}]}
    _write(full, "bottle.json", "x", crowds=[crowd(10000, 40, 50), crowd(10001, 20, 50)])
    _write(fast, "bottle.json", "y", crowds=[crowd(200, 7, 10), crowd(201, 5, 10)])  # 60 %
    _write(full, "gym-A-noisy.json", "x", **GYM)
    _write(fast, "gym-A-noisy.json", "y",
           methods={"crowdskill": {"successes": 9, "starts": 10}})  # 7/50 against 9/10
    _write(full, "control.json", "x", resynth_p99_ms=4.0)
    _write(fast, "control.json", "y", resynth_p99_ms=4.4)       # 10 %: within
    text, moved = summary.compare(fast, full)
    assert moved == ["gym-A-noisy: crowdskill"]
    assert "| bottle.json | crowdskill, beneath | 60/100" in text
    _write(fast, "control.json", "y", resynth_p99_ms=6.0)
    assert summary.compare(fast, full)[1] == ["control: resynth_p99_ms",
                                               "gym-A-noisy: crowdskill"]
    assert summary.main(["--compare", str(fast), str(full)]) == 1
    # a timing measured at another size (the fast set's smaller library) is not compared
    _write(full, "library.json", "x", cells=11751, route_p99_ms=2.0)
    _write(fast, "library.json", "y", cells=3956, route_p99_ms=0.5)
    text, moved = summary.compare(fast, full)
    assert "library: route_p99_ms" not in moved and "not compared (other size)" in text
    _write(fast, "library.json", "y", cells=11751, route_p99_ms=0.5)
    assert "library: route_p99_ms" in summary.compare(fast, full)[1]
