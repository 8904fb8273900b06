"""The learned OGBench baselines at their reference scale (PyTorch): GCBC's hindsight
goals, that it learns to head for the goal it is given, its plateau rule, its errors,
and ``eval ogbench-agent`` end to end."""
import json

import numpy as np
import pytest

pytest.importorskip("torch")

from crowdskill.agents.data import episode_ends, future_goals, relabel  # noqa: E402
from crowdskill.agents.gcbc import GCBC  # noqa: E402
from crowdskill.demonstrations import Demonstration  # noqa: E402
from crowdskill.space import StateSpace  # noqa: E402

PLANE = StateSpace(["x", "y"], [-5.0, -5.0], [5.0, 5.0])
STEER = StateSpace(["ux", "uy"], [-1.0, -1.0], [1.0, 1.0])


def test_hindsight_goals_are_later_states_of_the_same_episode():
    lengths = [3, 1, 5, 2]
    ends = episode_ends(lengths)
    episode = np.repeat(np.arange(len(lengths)), lengths)
    rows = np.tile(np.arange(ends[-1] + 1), 200)
    g = future_goals(rows, ends, np.random.default_rng(0))
    assert (episode[g] == episode[rows]).all()
    last = rows == ends[rows]
    assert (g[last] == rows[last]).all() and (g[~last] > rows[~last]).all()
    # uniform over the later states: the 5-step episode's first row reaches all four
    assert set(g[rows == 4]) == {5, 6, 7, 8}


def _straight_lines(n, rng, steps=15):
    """Episodes that each move at a constant heading: a later state's goal lies along the
    control, so a goal-conditioned policy must steer toward its goal."""
    out = []
    for _ in range(n):
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        x0 = rng.uniform(-2, 2, 2)
        s = x0 + 0.2 * np.arange(steps)[:, None] * u
        out.append(Demonstration(t=0.1 * np.arange(steps), states=s,
                                 controls=np.tile(u, (steps, 1))))
    return out


def test_gcbc_learns_to_head_for_the_goal_it_is_given():
    rng = np.random.default_rng(1)
    pol = GCBC(PLANE, STEER, hidden=(64, 64), batch_size=256, max_steps=1500,
               eval_every=250, patience=50, seed=0).fit(_straight_lines(400, rng))
    cos = []
    for _ in range(100):
        s, d = rng.uniform(-1.5, 1.5, 2), rng.normal(size=2)
        d /= np.linalg.norm(d)
        pol.set_goal(s + 2.0 * d)
        pol.reset(s)
        u = pol(s)
        cos.append(u @ d / np.linalg.norm(u))
    assert np.mean(cos) > 0.9, np.mean(cos)
    t = pol.training_
    assert t["stopped"] == "max_steps" and t["steps"] == 1500 and t["val_episodes"] == 20
    assert t["history"][-1][2] < t["history"][0][2]   # the validation loss fell


def test_gcbc_stops_at_a_plateau_and_keeps_its_best_weights():
    rng = np.random.default_rng(2)
    pol = GCBC(PLANE, STEER, hidden=(32,), batch_size=128, max_steps=100_000,
               eval_every=50, patience=3, min_gain=0.05, seed=0).fit(_straight_lines(100, rng))
    t = pol.training_
    assert t["stopped"] == "plateau" and t["steps"] < 100_000
    steps, _, val = np.array(t["history"]).T
    assert steps[-1] == t["steps"] and len(val) > 3
    # a plateau: none of the last three checks beat the best before it by 5 %
    assert all(val[k] >= 0.95 * val[:k].min() for k in range(len(val) - 3, len(val)))
    # the weights kept are the lowest validation loss's, not the last
    assert t["best_val_loss"] == val.min() and t["best_step"] == steps[val.argmin()]


def test_gcbc_names_what_it_cannot_use():
    demos = _straight_lines(5, np.random.default_rng(3))
    with pytest.raises(ValueError, match=r"goal_dims \['z'\]"):
        GCBC(PLANE, STEER, goal_dims=["z"], max_steps=1).fit(demos)
    with pytest.raises(ValueError, match="at least two episodes"):
        GCBC(PLANE, STEER, max_steps=1).fit(demos[:1])
    with pytest.raises(ValueError, match="batch_size"):
        GCBC(PLANE, STEER, batch_size=0)


@pytest.mark.parametrize("agent", ["gcbc", "gcivl"])
def test_eval_ogbench_agent_reports_its_budget_and_its_ledger_line(agent, tmp_path,
                                                                   monkeypatch):
    """A reference-scale agent on a generated test-seed dataset: the official tasks with
    eval ogbench's episode seeds, the steps it trained beside the reference's, a cut
    budget said so, and the evaluation in the test ledger."""
    from crowdskill.cli import main
    from crowdskill.evaluation import ledger
    monkeypatch.setenv("CROWDSKILL_LEDGER", str(tmp_path / "ledger.jsonl"))
    name, js = "pointmaze-medium-stitch-v0", tmp_path / "agent.json"
    assert main(["eval", "ogbench-agent", "--agent", agent, "--dataset", name,
                 "--dataset-seeds", "10000", "--episodes", "40", "--data",
                 str(tmp_path / "data"), "--tasks", "1", "--episodes-per-task", "2",
                 "--max-steps", "20", "--threads", "1", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    b = r["baseline_budgets"][agent]
    assert b["steps"] == [20] and b["stopped"] == ["max_steps"]
    assert b["reference_steps"] == 1_000_000 and "20 steps" in b["cut"]
    assert b["hidden"] == [512, 512, 512] and b["batch_size"] == 1024
    if agent == "gcivl":   # the reference's stitch setting: half the actor's goals random
        assert b["config"]["actor_p_future"] == 0.5 and b["config"]["discount"] == 0.99
    (run,) = r["runs"]
    assert run["tasks"][0]["task_id"] == 1 and run["tasks"][0]["episodes"] == 2
    # every training episode learned from, the dataset's validation file validated on
    assert run["val_path"].endswith(f"{name}-val.npz") and run["training"]["episodes"] == 40
    assert r["held_out"] is True and run["ledger_seen"] == 0
    assert ledger.seen(tmp_path / "ledger.jsonl") == {(f"ogbench:{name}", 10000): 1}


def test_every_recorded_agent_file_ran_the_reference_on_test_datasets():
    """Each recorded agent file (`eval ogbench-agent`) trained the reference network on
    test-seed datasets, says per seed how long, and says where the budget was cut."""
    from pathlib import Path
    from crowdskill.agents.gcbc import CONFIG
    results = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    files = [p for p in sorted(results.glob("ogbench-*.json"))
             if "agent" in json.loads(p.read_text())]
    if not files:
        pytest.skip("no agent evaluation recorded")
    for path in files:
        r = json.loads(path.read_text())
        b = r["baseline_budgets"][r["agent"]]
        assert b["hidden"] == list(CONFIG["hidden"]) and b["batch_size"] == CONFIG["batch_size"]
        assert all(s >= 10_000 for s in r["plan"]["dataset_seeds"]), path.name
        assert b["steps"] == [x["training"]["steps"] for x in r["runs"]], path.name
        short = any(why == "max_steps" and s < b["reference_steps"]
                    for s, why in zip(b["steps"], b["stopped"]))
        assert (b["cut"] is not None) == short, path.name


def test_relabelling_mixes_the_state_itself_later_states_and_any_state():
    ends = episode_ends([400, 400])
    rows = np.zeros(4000, np.int64) + 10
    rng = np.random.default_rng(4)
    assert (relabel(rows, ends, rng, p_current=1.0, p_future=0.0) == 10).all()
    far = relabel(rows, ends, rng, p_current=0.0, p_future=0.0, pool=np.arange(400, 800))
    assert far.min() >= 400 and len(set(far)) > 300   # the pool's, spread over it
    geo = relabel(rows, ends, rng, p_current=0.0, p_future=1.0, discount=0.9)
    assert (geo > 10).all() and abs((geo - 10).mean() - 10.0) < 0.6   # mean 1 / (1 - 0.9)
    mix = relabel(rows, ends, rng, p_current=0.2, p_future=0.5, discount=0.9)
    assert abs((mix == 10).mean() - 0.2) < 0.03 and abs((mix >= 400).mean() - 0.15) < 0.03


def test_gcivl_values_nearer_goals_higher():
    from crowdskill.agents.gcivl import GCIVL
    rng = np.random.default_rng(5)
    pol = GCIVL(PLANE, STEER, hidden=(64, 64), value_hidden=(64, 64), batch_size=256,
                max_steps=2500, eval_every=500, seed=0).fit(_straight_lines(400, rng))
    s = np.array([[0.0, 0.0]] * 3)
    g = np.array([[0.2, 0.0], [1.0, 0.0], [2.4, 0.0]])   # 1, 5 and 12 steps away
    v = pol.value(s, g)
    assert v[0] > v[1] > v[2] and v[2] < -4.0, v
    assert pol.training_["steps"] == 2500 and pol.training_["stopped"] == "max_steps"
    with pytest.raises(ValueError, match="unknown GCIVL settings"):
        GCIVL(PLANE, STEER, temperature=1.0)
    with pytest.raises(ValueError, match="add up to 1.1"):
        GCIVL(PLANE, STEER, value_p_current=0.6, value_p_future=0.5)


def _random_walks(n, rng, steps=30):
    """Episodes of random headings: most controls lead away from a later state, so
    cloning them is weak, and weighting them by the advantage picks the good ones."""
    out = []
    for _ in range(n):
        a = rng.uniform(0, 2 * np.pi, steps)
        u = np.c_[np.cos(a), np.sin(a)]
        s = rng.uniform(-1, 1, 2) + np.r_[np.zeros((1, 2)), np.cumsum(0.2 * u, 0)[:-1]]
        out.append(Demonstration(t=0.1 * np.arange(steps), states=s, controls=u))
    return out


def test_gcivl_weights_the_controls_that_lead_to_the_goal():
    """AWR: on random walks GCIVL's actor steers toward the goal harder than GCBC's
    (a wrong sign or no weighting would not)."""
    from crowdskill.agents.gcivl import GCIVL
    demos = _random_walks(200, np.random.default_rng(6))
    small = {"hidden": (64, 64), "batch_size": 128, "max_steps": 1500, "eval_every": 500,
             "seed": 0}
    ivl = GCIVL(PLANE, STEER, value_hidden=(64, 64), **small).fit(demos)
    bc = GCBC(PLANE, STEER, patience=50, **small).fit(demos)

    def toward(pol):   # the control's component toward a goal 5 steps away
        r, out = np.random.default_rng(7), []
        for _ in range(200):
            x, d = r.uniform(-1, 1, 2), r.normal(size=2)
            d /= np.linalg.norm(d)
            pol.set_goal(x + 1.0 * d)
            out.append(pol(x) @ d)
        return np.mean(out)
    assert toward(ivl) > toward(bc) + 0.2, (toward(ivl), toward(bc))


def test_training_keeps_the_lowest_loss_and_stops_at_a_plateau():
    from crowdskill.agents.training import train
    losses = iter([1.0, 0.5, 0.52, 0.49, 0.51, 0.6, 0.3])
    k = [0]

    def step():
        k[0] += 1
        return 0.0
    record, kept = train(step, lambda: next(losses), lambda: {"step": k[0]}, max_steps=100,
                         eval_every=10, patience=3, min_gain=0.05)
    # 0.52, 0.49 and 0.51 none 5 % below 0.5: a plateau at the fifth check; 0.49 kept
    assert record["stopped"] == "plateau" and record["steps"] == 50
    assert kept == {"step": 40} and record["best_step"] == 40 and record["best_val_loss"] == 0.49
    with pytest.raises(RuntimeError, match="validation loss is nan"):
        train(step, lambda: float("nan"), None, max_steps=5, eval_every=5)
