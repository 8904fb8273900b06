"""The evaluation harness: seeds by role, the episode runner, tuning, provenance."""
import json

import numpy as np
import pytest

from crowdskill.evaluation import (Provenance, TestSeedError, TuningSplit, evaluate,
                                   grid_search, role_of, run_episode, starts_for, write_result)


class BlockTask:
    """The block of the paper's Fig. 2 as an evaluation task: reach x = 0.8, at rest."""

    def __init__(self):
        from crowdskill.envs.block import BlockEnv
        self.env = BlockEnv(max_steps=80)
        self.space, self.controls = self.env.state_space(), self.env.control_space()
        self.max_steps = 80

    def make_env(self):
        return self.env

    def reset(self, env, start, seed=None):
        env.reset(seed=seed, options={"state": start, "goal": [0.8, 0.0]})
        return env.state.copy()

    def step(self, env, u):
        _, r, term, trunc, info = env.step(u)
        return env.state.copy(), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success"))

    @staticmethod
    def dt(env):
        return env.dt


class PD:
    def __init__(self, kp):
        self.kp, self.resets = kp, []

    def reset(self, start):
        self.resets.append(np.array(start))

    def __call__(self, s, t):
        return np.array([self.kp * (0.8 - s[0]) - 3.0 * s[1]])


def test_seed_roles_are_disjoint_and_tuning_refuses_test_seeds():
    assert role_of(0) == role_of(9_999) == "tuning"
    assert role_of(10_000) == role_of(10_004) == "test"
    with pytest.raises(ValueError):
        role_of(-1)
    with pytest.raises(TestSeedError):
        TuningSplit(crowd_seeds=(100, 10_002))
    with pytest.raises(TestSeedError):
        TuningSplit(crowd_seeds=(100,), start_seed=10_000)
    sampler = lambda rng: rng.uniform(0, 1, 2)
    split = TuningSplit((100, 101), start_seed=5, n_starts=4)
    a, b = split.starts(sampler, 0), split.starts(sampler, 1)
    assert len(a) == 4 and not np.allclose(a, b)
    # the same number in another role is another stream
    ev = starts_for("evaluation", 5, 4, sampler, 0)
    assert not np.allclose(a, ev)
    np.testing.assert_array_equal(a, split.starts(sampler, 0))  # and reproducible


def test_grid_search_takes_only_a_tuning_split_and_counts_its_budget():
    task = BlockTask()
    sampler = lambda rng: np.array([rng.uniform(0.1, 0.4), 0.0])
    with pytest.raises(TypeError):
        grid_search(task, [{"kp": 1.0}], lambda p, ci: PD(**p), (100,), sampler)
    split = TuningSplit((100, 101), n_starts=3)
    logged = []
    best, scores, used = grid_search(task, [{"kp": 0.0}, {"kp": 8.0}], lambda p, ci: PD(**p),
                                     split, sampler, log=logged.append)
    assert best == {"kp": 8.0} and used == 2 * 2 * 3
    assert scores[0]["successes"] == 0 and scores[1]["successes"] > 0
    # a tie goes to the first candidate, and the log says so
    best, _, _ = grid_search(task, [{"kp": 0.0}, {"kp": -1.0}], lambda p, ci: PD(**p), split,
                             sampler, log=logged.append)
    assert best == {"kp": 0.0} and "tie" in logged[-1]


def test_a_tuning_split_prefers_a_candidate_only_where_its_interval_says_so():
    from crowdskill.evaluation.tuning import apart, wilson
    lo, hi = wilson(16, 200)
    assert 0.045 < lo < 0.08 and 0.11 < hi < 0.13        # about 8 % +- 4
    assert not apart(10, 20, 5, 20)                       # two crowds x ten starts: noise
    assert apart(70, 200, 42, 200) and not apart(70, 200, 62, 200)
    task = BlockTask()
    sampler = lambda rng: np.array([rng.uniform(0.1, 0.4), 0.0])
    split = TuningSplit((100, 101), n_starts=3)
    logged = []

    class Gated(PD):  # solves from the starts below ``limit`` only
        def __init__(self, limit):
            super().__init__(8.0)
            self.limit = limit

        def __call__(self, s, t):
            return super().__call__(s, t) if self.resets[-1][0] < self.limit else np.zeros(1)

    build = lambda p, ci: Gated(p["limit"])
    # the second solves more, but six episodes cannot tell them apart: the default stays
    cands = [{"limit": 0.25}, {"limit": 0.35}]
    plain, s1, _ = grid_search(task, cands, build, split, sampler, log=logged.append)
    kept, s2, _ = grid_search(task, cands, build, split, sampler, log=logged.append,
                              tell_apart=True)
    assert 0 < s1[0]["successes"] < s1[1]["successes"] < 6 and plain == {"limit": 0.35}
    assert kept == {"limit": 0.25} and "not told apart" in logged[-1]
    assert s2[0]["ci95"][0] <= s2[0]["successes"] / 6 <= s2[0]["ci95"][1]
    # what the interval does tell apart is chosen
    best, _, _ = grid_search(task, [{"limit": 0.0}, {"limit": 1.0}], build, split, sampler,
                             log=logged.append, tell_apart=True)
    assert best == {"limit": 1.0}
    # forked workers run the same episodes
    _, s3, _ = grid_search(task, cands, build, split, sampler, log=logged.append, jobs=2)
    assert [s["successes"] for s in s3] == [s["successes"] for s in s1]


def test_a_tie_goes_to_the_coarser_library_and_only_a_tie():
    from crowdskill.evaluation import coarser
    task = BlockTask()
    sampler = lambda rng: np.array([rng.uniform(0.1, 0.4), 0.0])
    split = TuningSplit((100,), n_starts=3)
    gains = {1.0: 0.0, 2.0: -1.0, 0.5: 8.0}  # factor -> a PD gain: 0 and -1 both fail
    build = lambda p, ci: PD(gains[p["cell_size_factor"]])
    logged = []
    best, _, _ = grid_search(task, [{"cell_size_factor": 1.0}, {"cell_size_factor": 2.0}],
                             build, split, sampler, log=logged.append, prefer=coarser)
    assert best == {"cell_size_factor": 2.0} and "preferred" in logged[-1]
    # more successes beat coarseness: the finest, listed last, wins outright
    best, _, _ = grid_search(task, [{"cell_size_factor": 2.0}, {"cell_size_factor": 0.5}],
                             build, split, sampler, log=logged.append, prefer=coarser)
    assert best == {"cell_size_factor": 0.5}
    # equal preference: the first listed
    best, _, _ = grid_search(task, [{"cell_size_factor": 1.0, "k": 1},
                                    {"cell_size_factor": 1.0, "k": 2}],
                             build, split, sampler, log=logged.append, prefer=coarser)
    assert best == {"cell_size_factor": 1.0, "k": 1}
    # Sobol cells: fewer centres first, then the larger multiple of their spacing
    assert coarser({"cells": 256, "spacing": 1.0}) > coarser({"cells": 1024, "spacing": 2.0})
    assert coarser({"cells": 256, "spacing": 2.0}) > coarser({"cells": 256, "spacing": 1.0})
    # parameters without cells are all equal: their ties go to the first listed
    assert coarser({"k": 1}) == coarser({"k": 5})


def test_episode_runner_resets_counts_modes_and_uses_the_task_success():
    task = BlockTask()
    pol = PD(8.0)
    env = task.make_env()
    ep = run_episode(task, env, pol, np.array([0.2, 0.0]), seed=0)
    assert ep.success and ep.terminated and not ep.truncated
    np.testing.assert_allclose(pol.resets[-1], [0.2, 0.0])
    assert ep.modes == {"direct": ep.steps} and ep.states.shape == (ep.steps, 2)
    slow = run_episode(task, env, PD(0.0), np.array([0.2, 0.0]), seed=0)
    assert not slow.success and slow.truncated and slow.steps == task.max_steps
    r = evaluate(task, {"pd": PD(8.0), "idle": PD(0.0)}, [np.array([0.2, 0.0])] * 2)
    assert r["pd"].successes == 2 and r["idle"].successes == 0
    assert r["pd"].solved == [True, True] and r["pd"].time_to_solve_s > 0


def test_controller_modes_are_counted(tmp_path):
    from crowdskill.goals import Region
    from crowdskill.library import KnowledgeLibrary
    from crowdskill.mentors.block import pd_mentor, record
    from crowdskill.synthesis import SkillController
    task = BlockTask()
    rng = np.random.default_rng(0)
    lib = KnowledgeLibrary(task.space, task.controls, cell_size=0.05, segment_points=5)
    for i in range(10):
        lib.add(record(task.env, pd_mentor(0.8, kp=5.0, kd=3.0, noise=0.2, rng=rng),
                       [rng.uniform(0.1, 0.5), 0.0], 100, seed=i))
    goal = Region(lib.space, {"x": (0.77, 0.83), "v": (-0.05, 0.05)})
    ctrl = SkillController(lib, goal)
    ep = run_episode(task, task.make_env(), ctrl, np.array([0.3, 0.0]), seed=0)
    assert ep.modes["route"] > 0 and set(ep.modes) <= {"route", "borrowed", "hold", "approach",
                                                     "fallback"}


def test_a_goal_without_cells_is_said_loudly():
    from crowdskill.goals import Region
    from crowdskill.library import KnowledgeLibrary
    from crowdskill.mentors.block import pd_mentor, record
    from crowdskill.synthesis import SkillController
    task = BlockTask()
    lib = KnowledgeLibrary(task.space, task.controls, cell_size=0.05, segment_points=5)
    rng = np.random.default_rng(0)
    for i in range(3):  # mentors who go to 0.3 at most
        lib.add(record(task.env, pd_mentor(0.3, kp=5.0, kd=3.0, noise=0.1, rng=rng),
                       [0.1, 0.0], 60, seed=i))
    goal = Region(lib.space, {"x": (0.77, 0.83)})
    with pytest.warns(UserWarning, match="no demonstration reaches the goal region; nearest "
                                         "archived state is"):
        ctrl = SkillController(lib, goal)
    ctrl.reset()
    ctrl(np.array([0.2, 0.0]), 0.0)
    assert ctrl.decision.mode == "fallback" and ctrl.decision.reason == "goal has no cell"


def test_provenance_is_stamped(tmp_path):
    prov = Provenance(argv=["crowdskill", "eval"], seeds={"crowds": [1]})
    out = write_result(tmp_path / "r.json", {"x": 1}, prov)
    r = json.loads((tmp_path / "r.json").read_text())
    assert r == out and r["x"] == 1
    p = r["provenance"]
    assert len(p["commit"]) == 40 and isinstance(p["dirty"], bool)
    assert p["argv"] == ["crowdskill", "eval"] and p["seeds"] == {"crowds": [1]}
    assert p["versions"]["numpy"] == np.__version__ and p["wall_s"] >= 0


def test_same_code_as_compares_the_code_not_the_commit():
    import subprocess
    from crowdskill.evaluation.provenance import CODE_PATHS
    prov = Provenance()
    if prov.dirty:
        pytest.skip("the checkout's code is modified: same_code_as is False by design")
    assert prov.same_code_as(prov.commit)
    assert not prov.same_code_as(None) and not prov.same_code_as("0" * 40)
    # against git's own answer for the recent history: commits that changed only
    # results or docs count as the same code, the others not
    git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True)
    recent = git("rev-list", "--max-count=40", "HEAD").stdout.split()[1:]
    # ... and the commit before the newest change to the code, which has other code
    # however many commits of results and docs came since
    changed = git("rev-list", "--max-count=1", "HEAD", "--", *CODE_PATHS).stdout.split()
    before = git("rev-parse", "--verify", "--quiet", f"{changed[0]}^").stdout.split() if changed else []
    if not before:
        pytest.skip("no commit before the code's newest change in this clone")
    seen = set()
    for c in recent + before:
        same = git("diff", "--quiet", c, prov.commit, "--", *CODE_PATHS).returncode == 0
        assert prov.same_code_as(c) == same, c
        seen.add(same)
    assert False in seen  # some older commit has other code


def test_a_result_records_the_code_it_imported_and_is_stale_only_when_that_changes():
    """A result is stale when a file it imported changes, not when the service does."""
    import json

    from crowdskill.evaluation.provenance import CODE_PATHS
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", (
        "import json; from crowdskill.evaluation import Provenance; "
        "import crowdskill.gp; print(json.dumps(Provenance().to_dict()['code']))")],
        capture_output=True, text=True, check=True).stdout
    code = json.loads(out)
    assert {"src/crowdskill/gp.py", "src/crowdskill/evaluation/provenance.py",
            "pyproject.toml"} <= set(code)
    assert "src/crowdskill/service/app.py" not in code
    prov = Provenance()
    if prov.dirty:
        pytest.skip("the checkout's code is modified: same_code_as is False by design")
    git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True)
    for c in git("rev-list", "--max-count=30", "HEAD").stdout.split()[1:]:
        changed = set(git("diff", "--name-only", c, prov.commit, "--",
                          *CODE_PATHS).stdout.split())
        if not changed:
            continue
        kept = sorted(set(code) - changed)
        assert prov.same_code_as(c, kept)
        assert not prov.same_code_as(c, kept + sorted(changed)[:1])
        return
    pytest.skip("no code change in the recent history of this clone")


def test_a_jobs_code_is_what_it_imports_not_every_command_the_parser_loaded():
    """The command line's parser loads every command's module (the service's, the
    benchmarks'); a bottle tuning's code is what the tuning imports, so a change to the
    service does not make it stale, while a change to what it runs does."""
    import json
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", (
        "import json; from crowdskill.cli import build_parser; build_parser(); "
        "from crowdskill.evaluation.provenance import imported_code; "
        "print(json.dumps(imported_code('crowdskill.jobs.bottle_tune')))")],
        capture_output=True, text=True, check=True).stdout
    code = set(json.loads(out))
    assert {"src/crowdskill/jobs/bottle_tune.py", "src/crowdskill/jobs/bottle_methods.py",
            "src/crowdskill/synthesis/controller.py", "src/crowdskill/envs/bottle.py",
            "src/crowdskill/evaluation/provenance.py", "pyproject.toml"} <= code
    assert not {f for f in code if "/service/" in f or "/bench/" in f or "ogbench" in f}


def test_the_code_a_result_runs_is_under_the_provenance_code_paths():
    """A result is stale when the code it ran changes: every module the result set runs
    with ``--task PATH:function`` must lie under ``CODE_PATHS``, or a change to it would
    leave the result looking fresh."""
    import re
    from pathlib import Path
    from crowdskill.evaluation.provenance import CODE_PATHS
    root = Path(__file__).resolve().parents[1]
    script = (root / "benchmarks" / "regenerate.sh").read_text()
    tasks = re.findall(r"--task\s+(\S+?):\w+", script)
    assert len(tasks) >= 2  # the two example tasks of the result set
    for path in tasks:
        assert (root / path).is_file(), path
        assert Path(path).parts[0] in CODE_PATHS, f"{path} is not under {CODE_PATHS}"


def test_every_test_seed_evaluation_counts_in_the_one_ledger(tmp_path, monkeypatch):
    """A test seed's first evaluation is the held-out one, whatever file (or none) the
    result went to; a tuning seed is not recorded."""
    from crowdskill.evaluation import ledger
    path = tmp_path / "ledger.jsonl"
    monkeypatch.setenv("CROWDSKILL_LEDGER", str(path))
    prov = Provenance(argv=["crowdskill", "eval"])
    assert ledger.record(None, "bottle", 10000, {"crowdskill": 3}, prov) == 0
    assert ledger.record(tmp_path / "elsewhere" / "b.json", "bottle", 10000, {}, prov) == 1
    assert ledger.record(None, "bottle", 10001, {}, prov) == 0
    assert ledger.record(None, "bottle", 100, {}, prov) is None   # a tuning seed
    assert ledger.seen(path) == {("bottle", 10000): 2, ("bottle", 10001): 1}
    assert [e["result_file"] for e in ledger.entries(path)][:2] == [
        None, str(tmp_path / "elsewhere" / "b.json")]
