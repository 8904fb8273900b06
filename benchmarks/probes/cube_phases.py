"""Probe, not part of the package: crowdskill on OGBench cube-single in two phases, each
with its own library (docs/design.md, "Two phases, each its own library"). Nothing in
`src/` or any result file depends on it; it is kept so that the numbers quoted there
can be remade.

    python benchmarks/probes/cube_phases.py PARTS_DIR NPARTS NTASKS [key=value ...]

PARTS_DIR holds the parts of a `crowdskill data ogbench cube-single-play-v0 --seed 100`
generation (`.cube-single-play-v0.parts/train-*.npz`); the first NPARTS are read (about
19 episodes each). Tasks: NTASKS of our own drawing from the tuning stream of seed 100
and the table sampler `tune ogbench` uses (tuning role; no test seed).

- reach: the effector less the cube (3), the relative yaw as cos and sin of 4x, the
  gripper opening, the gripper's contact and the cube's height; goal: held and lifted.
  Its cells do not depend on where the cube lies.
- carry: the cube's position, the gripper opening and contact; goal: the task's.
- The phase is "carry" while the gripper touches the cube and the cube is off the table.

Options: factor (cell size x the segment scale), asinh=S (the relative position as
asinh(rel / S), S in observation units, 0.1 = 1 cm), rw, cw, kw (weights: > 1 makes
cells finer along rel, the cube's position, contact), box=1 (the carry's goal with its
box), sticky=1 (carry while the contact lasts once lifted), carry_rel=1, skip=N (start
at task N of the stream), trace=I, and the controller's knobs (lookahead=3 ...).
The design.md rows of 13/20 and 15/20:

    ... 28 20 asinh=0.1 factor=0.5 cw=2 box=1 sticky=1 [skip=20]
"""
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from crowdskill.demonstrations import Demonstration
from crowdskill.envs.ogbench_cube import CubeTask, GOAL_TOLERANCE
from crowdskill.evaluation.seeds import role_rng
from crowdskill.goals import Region
from crowdskill.jobs.ogbench_data import episodes_of
from crowdskill.jobs.ogbench_eval import build_library
from crowdskill.jobs.ogbench_tune import _table_sampler
from crowdskill.space import StateSpace
from crowdskill.synthesis import GoalConditioned

# observation units (m x 10); the cube rests at 0.2
LIFTED = 0.6          # the reach's goal: 4 cm above rest
CARRIED = 0.45        # the carry's test: 2.5 cm above rest
HELD = 0.5            # contact


STICKY = False  # once carrying, carry while the contact lasts
BOX = False  # the carry's goal region with its box (as CubeTask's), not the predicate only
S0 = None  # rel as asinh(rel / S0): fine near the cube, coarse far from it


def features(O):
    """rows (N, 28) -> (N, 10): rel (3), cos4d, sin4d, gripper, contact, cube (3)."""
    rel = O[:, 12:15] - O[:, 19:22]
    if S0:
        rel = np.arcsinh(rel / S0)
    d = np.arctan2(O[:, 16], O[:, 15]) - np.arctan2(O[:, 27], O[:, 26])
    return np.column_stack([rel, np.cos(4 * d), np.sin(4 * d), O[:, 17], O[:, 18], O[:, 19:22]])


NAMES = ["rel_x", "rel_y", "rel_z", "cos4d", "sin4d", "gripper", "contact", "cube_x", "cube_y",
         "cube_z"]


def ranges(rw, cw, kw):
    """Each dimension's range divided by its weight: a weight w > 1 makes cells w times
    finer along it (rel: the effector less the cube; cube: its position; contact)."""
    base = {"rel_x": (-5, 5), "rel_y": (-8, 8), "rel_z": (-1, 4), "cos4d": (-1, 1),
            "sin4d": (-1, 1), "gripper": (0, 3), "contact": (0, 1), "cube_x": (-2.5, 2.5),
            "cube_y": (-4, 4), "cube_z": (-0.5, 4)}
    w = {"rel_x": rw, "rel_y": rw, "rel_z": rw, "contact": kw, "cube_x": cw, "cube_y": cw,
         "cube_z": cw}
    if S0:
        for n in ("rel_x", "rel_y", "rel_z"):
            base[n] = tuple(np.arcsinh(np.array(base[n]) / S0))
    return {n: (lo / w.get(n, 1.0), hi / w.get(n, 1.0)) for n, (lo, hi) in base.items()}


class Phase:
    def __init__(self, names, rng_, task):
        self.cols = [NAMES.index(n) for n in names]
        self.space = StateSpace(names, [rng_[n][0] for n in names], [rng_[n][1] for n in names],
                                tolerance=50.0)
        self.controls = task.controls


class Probe(CubeTask):
    def __init__(self):
        super().__init__("cube-single-play-v0")
        self.space = StateSpace(NAMES, [-10] * 3 + [-1, -1, 0, 0, -3, -5, -1],
                                [10] * 3 + [1, 1, 3, 1, 3, 5, 5], tolerance=50.0)

    def observe(self, ob):
        O = np.atleast_2d(np.asarray(ob, np.float64))
        return features(O).reshape(np.shape(ob)[:-1] + (len(NAMES),))

    def reset(self, env, start, seed=None):
        from crowdskill.envs.ogbench import SeededGlobalRandom
        opts = ({"task_id": int(start)} if np.isscalar(start) else
                {"task_info": {k: np.asarray(v, np.float64) for k, v in start.items()}})
        with SeededGlobalRandom(seed):
            ob, info = env.reset(seed=seed, options=opts)
        self.target = np.asarray(info["goal"], np.float64)[[19, 20, 21]]
        return self.observe(ob)


class Phased:
    def __init__(self, reach, carry, ctrl, seed=100):
        self.reach, self.carry = reach, carry
        self.p_reach = GoalConditioned(reach[1], seed=seed, **ctrl)
        self.p_carry = GoalConditioned(carry[1], seed=seed, **ctrl)
        k = reach[0].space.names.index("contact"), reach[0].space.names.index("cube_z")
        self.p_reach.set_goal(Region(reach[0].space, predicate=lambda S: (S[:, k[0]] >= HELD) &
                                     (S[:, k[1]] >= LIFTED), name="held and lifted"))

    def set_target(self, c):
        cols = [self.carry[0].space.names.index(n) for n in ("cube_x", "cube_y", "cube_z")]
        r = GOAL_TOLERANCE
        box = ({n: (v - r, v + r) for n, v in zip(("cube_x", "cube_y", "cube_z"), c)}
               if BOX else None)  # a box: holding pulls toward its centre
        self.p_carry.set_goal(Region(self.carry[0].space, box,
                                     predicate=lambda S: ((S[:, cols] - c) ** 2).sum(1) <= r * r,
                                     name="cube at the target"))

    def reset(self, state):
        self.phase = None

    def __call__(self, state, t):
        # carry from a lift on, for as long as the gripper holds the cube (lowering it
        # onto the target is part of the carry)
        held = state[NAMES.index("contact")] >= HELD and (
            state[NAMES.index("cube_z")] >= CARRIED or (STICKY and self.phase == "carry"))
        ph, pol = ("carry", self.p_carry) if held else ("reach", self.p_reach)
        x = state[self.carry[0].cols if held else self.reach[0].cols]
        if ph != self.phase:
            pol.reset(x)
            self.phase = ph
        u = pol(x, t)
        self.decision = pol.decision
        return u


def load_parts(folder, n):
    files = sorted(Path(folder).glob("train-*.npz"))[:n]
    cols = {k: [] for k in ("observations", "actions", "terminals")}
    for f in files:
        with np.load(f) as z:
            for k in cols:
                cols[k].append(z[k])
    return {k: np.concatenate(v) for k, v in cols.items()}


def main():
    folder, nparts, ntasks = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    kw = dict(a.split("=") for a in sys.argv[4:])
    factor = float(kw.pop("factor", 1.0))
    rw = float(kw.pop("rw", 1.0))   # weights (> 1: finer cells): rel in reach,
    cw = float(kw.pop("cw", 1.0))   # the cube's position in carry,
    kw_ = float(kw.pop("kw", 1.0))  # contact in both
    trace = int(kw.pop("trace", -1))
    carry_rel = int(kw.pop("carry_rel", 0))
    skip = int(kw.pop("skip", 0))
    global S0, BOX, STICKY
    STICKY = bool(int(kw.pop("sticky", 0)))
    BOX = bool(int(kw.pop("box", 0)))
    S0 = float(kw.pop("asinh", 0)) or None
    ctrl = {"lookahead": 3, "horizon": 4, "min_step": 0.01, "stall_seconds": 1.0,
            "fallback_distance": 2.0}
    ctrl.update({k: (None if v == "None" else float(v) if "." in v else int(v))
                 for k, v in kw.items()})
    task = Probe()
    reach = Phase(["rel_x", "rel_y", "rel_z", "cos4d", "sin4d", "gripper", "contact", "cube_z"],
                  ranges(rw, 1.0, kw_), task)
    carry_names = ["cube_x", "cube_y", "cube_z", "gripper", "contact"]
    if carry_rel:  # the effector less the cube in the carry's cells too
        carry_names[3:3] = ["rel_x", "rel_y", "rel_z"]
    carry = Phase(carry_names, ranges(1.0, cw, kw_), task)
    data = load_parts(folder, nparts)
    X = task.observe(data["observations"])
    U = np.asarray(data["actions"], np.float64)
    dt = task.dt()
    eps = episodes_of(data)
    out = []
    for ph in (reach, carry):
        demos = [Demonstration(np.arange(b - a) * dt, X[a:b][:, ph.cols], U[a:b], mentor="oracle",
                               task=task.dataset, source="dataset", outcome="unknown")
                 for a, b in eps]
        t0 = time.time()
        lib, info = build_library(ph, demos, factor=factor)
        print(f"{ph.space.names}: {lib.n_cells} cells, t = {info['cell_size']:.4f}, "
              f"built {time.time() - t0:.0f} s", flush=True)
        out.append((ph, lib))
    pol = Phased(out[0], out[1], ctrl)
    env = task.make_env()
    rng = role_rng("tuning", 100, 0)
    sampler = _table_sampler()
    starts = [sampler(rng) for _ in range(skip + ntasks)]
    ok, modes = 0, Counter()
    np.set_printoptions(precision=2, suppress=True)
    for i, s in enumerate(starts):
        if i < skip:  # tasks of the stream already looked at
            continue
        state = task.reset(env, s, 100_000 + i)
        pol.set_target(task.target)
        pol.reset(state)
        zmax, succ, ph = 0.0, False, Counter()
        c0 = state[7:10].copy()
        for k in range(task.max_steps):
            u = pol(state, k * dt)
            modes[pol.decision.mode] += 1
            ph[pol.phase] += 1
            if i == trace and k % 5 == 0:
                print(k, pol.phase, state, np.asarray(u), pol.decision.mode,
                      f"dist {pol.decision.distance:.2f}")
            state, r, term, trunc, info = task.step(env, np.clip(u, -1, 1))
            zmax = max(zmax, state[9])
            if info.get("success"):
                succ = True
                break
        ok += succ
        print(f"task {i}: {'OK ' if succ else 'no '} steps {k + 1} cube moved "
              f"{np.linalg.norm(state[7:10] - c0) / 10:.3f} m, max z {zmax / 10:.3f}, "
              f"phases {dict(ph)}", flush=True)
    print(f"RESULT phases factor {factor} rw {rw} cw {cw} kw {kw_} asinh {S0} box {BOX} sticky {STICKY} {ctrl}:"
          f" {ok}/{ntasks} (tasks {skip}-{skip + ntasks - 1}), modes {dict(modes)}", flush=True)


if __name__ == "__main__":
    main()
