"""The command line a person meets: a mistake gets one line and exit code 2, and no
everyday command evaluates on a test seed unless asked."""
import subprocess
import sys

import pytest

from crowdskill.cli import build_parser
from crowdskill.evaluation.seeds import role_of

MISTAKES = [
    "library stats /nonexistent.sqlite",
    "library plot /nonexistent.sqlite",
    "library rebuild /nonexistent.sqlite /tmp/crowdskill-test-out.sqlite",
    "eval bottle --library /nonexistent.sqlite",
    "eval bottle --params /nonexistent.json",
    "eval bottle --store postgresql://nowhere",
    "eval ogbench --dataset no-such-dataset-v0",
    "tune ogbench --dataset no-such-dataset-v0",
    "data ogbench no-such-dataset-v0 --out /tmp/crowdskill-test-out",
    "import ogbench /nonexistent.npz",
    "eval gym --task /nonexistent.py:task",
    "eval gym --task no_such_module:task",
    "mentor add someone --store /nonexistent/folder/auth.sqlite",
]


@pytest.mark.parametrize("argv", MISTAKES)
def test_a_mistake_prints_one_line_and_exits_2(argv):
    r = subprocess.run([sys.executable, "-m", "crowdskill.cli", *argv.split()],
                       capture_output=True, text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and lines[0].startswith("crowdskill: "), r.stderr
    assert "Traceback" not in r.stderr


def _args(argv):
    return build_parser().parse_args(argv.split())


def test_everyday_commands_default_to_tuning_seeds():
    """A smoke test or a look at a library is not a held-out result: their defaults are
    tuning seeds and tuning tasks; the evaluations that report results take test seeds."""
    from crowdskill.jobs import gym_eval, ogbench_eval, stored_eval
    assert role_of(gym_eval.evaluation_seed(_args("eval gym --quick"))) == "tuning"
    assert role_of(gym_eval.evaluation_seed(_args("eval gym"))) == "test"
    assert role_of(stored_eval.LIBRARY_START_SEED) == "tuning"
    quick = ogbench_eval._plan(_args("eval ogbench --dataset pointmaze-medium-stitch-v0 "
                                     "--quick"))
    assert all(role_of(s) == "tuning" for s in quick["dataset_seeds"])
    assert all(isinstance(t, dict) for t in quick["tasks"])  # never the official ids
    full = ogbench_eval._plan(_args("eval ogbench --dataset pointmaze-medium-stitch-v0"))
    assert all(role_of(s) == "test" for s in full["dataset_seeds"])
    from crowdskill.jobs import bottle_eval
    demo = bottle_eval._plan(_args("demo bottle"))
    assert all(role_of(s) == "tuning" for s in demo["crowd_seeds"])
    assert all(role_of(s) == "test" for s in bottle_eval._plan(_args("eval bottle --crowds 5"))
               ["crowd_seeds"])


def test_a_job_in_the_background_logs_its_progress_and_running_count(monkeypatch):
    import io

    from crowdskill import progress
    out = io.StringIO()
    log = progress.LogLines(total=4, desc="crowdskill, beneath", unit="ep", stream=out,
                            every=0.0)
    for k in range(4):
        log.set_postfix(crowdskill=f"{k}/{k + 1} solved")
        log.update(1)
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and "crowdskill, beneath: 4/4 ep" in lines[-1]
    assert "crowdskill 3/4 solved" in lines[-1] and "min left" in lines[0]
    # where stderr is not a terminal, jobs get these lines, not a silent bar
    monkeypatch.setenv("CROWDSKILL_PROGRESS", "auto")
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert isinstance(progress.bar(total=3), progress.LogLines)


def test_the_readme_quick_start_runs(tmp_path, monkeypatch):
    """The README's Python example is code, not prose: it runs as printed."""
    import re
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    out = subprocess.run([sys.executable, "-c", blocks[0]], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "reached the goal after" in out.stdout
    assert (tmp_path / "block.sqlite").exists()
