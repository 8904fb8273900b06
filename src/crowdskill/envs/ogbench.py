"""OGBench (Park, Frans, Eysenbach, Levine, ICLR 2025) environments as crowdskill tasks.

The environments come from the ``ogbench`` package and run offline; only their datasets
are normally downloaded, so :mod:`crowdskill.jobs.ogbench_data` generates them from the
published recipe. Pointmaze: the state is the point's (x, y) in maze units (cells are
``maze_unit`` = 4 wide), the control its 2-D step command in [-1, 1] (the point moves
0.2 units per unit of command). The goal a policy may use is the reset's
``info["goal"]``; success is the environment's own ``info["success"]`` (the point within
1.0 of the goal).

The teleport maze: a step that ends within 1.5 of one of its two inbound pads moves the
point to one of the three outbound pads, drawn uniformly; one of them lies in a cell
walled in on all sides, from which no goal can be reached. The step's observation is
from before the move, so the data show it as a jump between two rows.

Seeds: OGBench jitters starts and goals with the global ``np.random``, so
``env.reset(seed=...)`` does not reproduce an episode; :meth:`OGBenchTask.reset` seeds
the global stream around each reset and restores it.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..goals import Region
from ..phases import Phases
from ..space import StateSpace
from ..tasks import UnknownName


@dataclass(frozen=True)
class DatasetSpec:
    """How a dataset is made: its environment, kind, episodes and steps per episode."""
    env_id: str
    kind: str          # "stitch", "navigate" (the point maze), "play" or "noisy"
    episodes: int
    steps: int

    @property
    def maze(self):
        """A point maze's dataset (else a manipulation one)."""
        return self.kind in ("stitch", "navigate")

    @property
    def family(self):
        """The environment's family: "pointmaze", "cube", "scene" or "puzzle"."""
        return self.env_id.split("-")[0]


DATASETS = {
    "pointmaze-medium-stitch-v0": DatasetSpec("pointmaze-medium-v0", "stitch", 5000, 201),
    "pointmaze-large-stitch-v0": DatasetSpec("pointmaze-large-v0", "stitch", 5000, 201),
    "pointmaze-giant-stitch-v0": DatasetSpec("pointmaze-giant-v0", "stitch", 5000, 201),
    "pointmaze-teleport-stitch-v0": DatasetSpec("pointmaze-teleport-v0", "stitch", 5000, 201),
    "pointmaze-medium-navigate-v0": DatasetSpec("pointmaze-medium-v0", "navigate", 1000, 1001),
    "pointmaze-large-navigate-v0": DatasetSpec("pointmaze-large-v0", "navigate", 1000, 1001),
    "pointmaze-giant-navigate-v0": DatasetSpec("pointmaze-giant-v0", "navigate", 500, 2001),
    "cube-single-play-v0": DatasetSpec("cube-single-v0", "play", 1000, 1001),
    "cube-single-noisy-v0": DatasetSpec("cube-single-v0", "noisy", 1000, 1001),
    "cube-double-play-v0": DatasetSpec("cube-double-v0", "play", 1000, 1001),
    "scene-play-v0": DatasetSpec("scene-v0", "play", 1000, 1001),
    "puzzle-3x3-play-v0": DatasetSpec("puzzle-3x3-v0", "play", 1000, 1001),
    "puzzle-4x4-play-v0": DatasetSpec("puzzle-4x4-v0", "play", 1000, 1001),
}

# OGBench paper main table and two later methods (success, fraction of 1)
PUBLISHED = {
    "pointmaze-medium-stitch-v0": {"GCBC": .23, "GCIVL": .70, "GCIQL": .21, "QRL": .80,
                                   "CRL": .0, "HIQL": .74, "GCIQL + graph search (TTGS)": .44,
                                   "CompDiffuser": 1.0},
    "pointmaze-large-stitch-v0": {"GCBC": .07, "GCIVL": .12, "GCIQL": .31, "QRL": .84,
                                  "CRL": .0, "HIQL": .13, "GCIQL + graph search (TTGS)": .29,
                                  "CompDiffuser": 1.0},
    "pointmaze-giant-stitch-v0": {"GCBC": .0, "GCIVL": .0, "GCIQL": .0, "QRL": .50, "CRL": .0,
                                  "HIQL": .0, "GCIQL + graph search (TTGS)": .98,
                                  "CompDiffuser": .68},
    "pointmaze-giant-navigate-v0": {"GCBC": .01, "GCIVL": .0, "GCIQL": .0, "QRL": .68,
                                    "CRL": .27, "HIQL": .46,
                                    "GCIQL + graph search (TTGS)": .92},
    # the teleport row as copied from the paper's arXiv v2 table in a third party's
    # notes: not read from the paper itself (docs/results.md)
    "pointmaze-teleport-stitch-v0": {"GCBC": .31, "GCIVL": .44, "GCIQL": .25, "QRL": .09,
                                     "CRL": .04, "HIQL": .34},
    "cube-single-play-v0": {"GCBC": .06, "GCIVL": .53, "GCIQL": .68, "QRL": .05, "CRL": .19,
                            "HIQL": .15},
    "cube-double-play-v0": {"GCBC": .01, "GCIVL": .36, "GCIQL": .40, "QRL": .01, "CRL": .10,
                            "HIQL": .06, "S2AW": .57},
    "scene-play-v0": {"GCBC": .05, "GCIVL": .42, "GCIQL": .51, "QRL": .05, "CRL": .19,
                      "HIQL": .38, "GAS": .74, "S2AW": .74},
    "puzzle-3x3-play-v0": {"GCBC": .02, "GCIVL": .06, "GCIQL": .95, "QRL": .01, "CRL": .03,
                           "HIQL": .12},
    "puzzle-4x4-play-v0": {"GCBC": .0, "GCIVL": .13, "GCIQL": .26, "QRL": .0, "CRL": .0,
                           "HIQL": .07, "S2AW": .41},
}


def spec(dataset):
    try:
        return DATASETS[dataset]
    except KeyError:
        raise UnknownName(f"no OGBench dataset {dataset!r} here (known: "
                       f"{', '.join(sorted(DATASETS))})") from None


def make_env(env_id, **kwargs):
    """An OGBench environment (registering OGBench's environments on first use)."""
    import gymnasium as gym
    import ogbench  # noqa: F401  (registers the environments)
    return gym.make(env_id, **kwargs)


# -- the maze as a grid ------------------------------------------------------------------
def free_cells(maze_map):
    """(i, j) of every free maze cell, row by row."""
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(np.asarray(maze_map) == 0))]


def grid_distances(maze_map, source):
    """Breadth-first search steps from cell ``source`` to every cell (-1: unreachable)."""
    m = np.asarray(maze_map)
    dist = np.full(m.shape, -1, int)
    dist[source] = 0
    queue = deque([source])
    while queue:
        i, j = queue.popleft()
        for di, dj in ((-1, 0), (0, -1), (1, 0), (0, 1)):
            n = (i + di, j + dj)
            if 0 <= n[0] < m.shape[0] and 0 <= n[1] < m.shape[1] and m[n] == 0 and dist[n] < 0:
                dist[n] = dist[i, j] + 1
                queue.append(n)
    return dist


class Oracle:
    """The recipe's oracle subgoal: the centre of the neighbouring cell (up, left, down,
    right, the first that is strictly nearer) on the breadth-first path from the point's
    cell to the goal's cell; the point's own cell when none is nearer. The same rule as
    the environment's ``get_oracle_subgoal``, with each goal's search done once."""

    def __init__(self, env):
        self.u = env.unwrapped
        self.maze = np.asarray(self.u.maze_map)
        self._dist = {}

    def subgoal(self, xy, goal_xy):
        g = self.u.xy_to_ij(goal_xy)
        if g not in self._dist:
            self._dist[g] = grid_distances(self.maze, g)
        d = self._dist[g]
        i, j = best = self.u.xy_to_ij(xy)
        for di, dj in ((-1, 0), (0, -1), (1, 0), (0, 1)):
            n = (i + di, j + dj)
            if (0 <= n[0] < d.shape[0] and 0 <= n[1] < d.shape[1] and self.maze[n] == 0
                    and d[n] < d[best]):
                best = n
        return np.array(self.u.ij_to_xy(best), np.float64)


def is_hallway(maze_map, cell):
    """A free cell with free cells on two opposite sides and walls on the other two."""
    m = np.asarray(maze_map)
    i, j = cell
    free = lambda a, b: 0 <= a < m.shape[0] and 0 <= b < m.shape[1] and m[a, b] == 0
    ns, ew = free(i - 1, j) and free(i + 1, j), free(i, j - 1) and free(i, j + 1)
    ns_wall = not free(i - 1, j) and not free(i + 1, j)
    ew_wall = not free(i, j - 1) and not free(i, j + 1)
    return (ns and ew_wall) or (ew and ns_wall)


class SeededGlobalRandom:
    """``with SeededGlobalRandom(seed):`` the global ``np.random`` stream seeded, and
    restored afterwards (OGBench draws its jitter, and the teleport maze its
    teleporters' outcomes, from it). Entered again, the same object goes on with its own
    stream where it left it, so an episode's steps can draw from it too."""

    def __init__(self, seed):
        self._state = np.random.RandomState(seed).get_state()

    def __enter__(self):
        self._saved = np.random.get_state()
        np.random.set_state(self._state)

    def __exit__(self, *exc):
        self._state = np.random.get_state()
        np.random.set_state(self._saved)
        return False


# -- the task ----------------------------------------------------------------------------
def task_for(dataset, phases="data"):
    """The evaluation task of ``dataset``: :class:`OGBenchTask` for a pointmaze,
    :class:`~.ogbench_cube.CubeTask` for the single cube (play or noisy), its phases
    found in the data (``phases="data"``) or written by hand (``"hand"``; a maze has
    one phase either way), :class:`~.ogbench_puzzle.PuzzleTask` for a puzzle (its
    events found in the data). The other manipulation datasets are made (``crowdskill data
    ogbench``) but have no task yet. A task's ``fit_phases(demos)`` is called on the
    demonstrations before its libraries are built."""
    sp = spec(dataset)
    if sp.maze:
        return OGBenchTask(dataset)
    if sp.env_id == "cube-single-v0":
        from .ogbench_cube import CubeTask
        return CubeTask(dataset, phases=phases)
    if sp.family == "puzzle":
        from .ogbench_puzzle import PuzzleTask
        return PuzzleTask(dataset, phases=phases)
    raise UnknownName(f"{dataset}: its data are made here (crowdskill data ogbench), but "
                      "there is no evaluation task for it yet (the point mazes, the "
                      "single cube and the puzzles have one)")


class OGBenchTask:
    """A pointmaze dataset's environment as an evaluation task (the harness's task
    protocol, :mod:`crowdskill.evaluation.episodes`). A start is a task id (1-5, the
    official evaluation tasks) or ``{"init_ij", "goal_ij"}`` (tasks of our own drawing,
    for tuning); ``episode_goal(env)`` is the goal the last reset gave, as a
    :class:`Region`; ``phases``: one (the whole task)."""

    goal_dims = None          # a goal gives every state dimension

    def __init__(self, dataset):
        self.dataset = dataset
        self.spec = spec(dataset)
        if not self.spec.maze:
            raise ValueError(f"{dataset}: a manipulation dataset (task_for gives its task)")
        env = make_env(self.spec.env_id)
        u = env.unwrapped
        self.maze_map = np.asarray(u.maze_map)
        self.unit = float(u._maze_unit)
        self.goal_tolerance = float(u._goal_tol)
        rows, cols = self.maze_map.shape
        lo = np.array(u.ij_to_xy((0, 0))) - self.unit / 2
        hi = np.array(u.ij_to_xy((rows - 1, cols - 1))) + self.unit / 2
        self.space = StateSpace(["x", "y"], lo, hi, units=["maze unit", "maze unit"])
        self.controls = StateSpace(["ax", "ay"], [-1.0, -1.0], [1.0, 1.0])
        self.phases = Phases.single(self.space)
        self.max_steps = int(env.spec.max_episode_steps)
        self._dt = float(u.dt)
        self.goal = None
        self._random = SeededGlobalRandom(None)   # reset gives each episode its own
        env.close()

    def make_env(self):
        return make_env(self.spec.env_id)

    def fit_phases(self, demos):
        """One phase whatever the data: the maze is one skill."""
        return self

    def reset(self, env, start, seed=None):
        opts = ({"task_id": int(start)} if np.isscalar(start)
                else {"task_info": {k: tuple(v) for k, v in start.items()}})
        env.unwrapped.action_space.seed(seed)  # the reset's settling steps sample it
        self._random = SeededGlobalRandom(seed)
        with self._random:
            ob, info = env.reset(seed=seed, options=opts)
        self.goal_xy = np.asarray(info["goal"], np.float64)[:2]
        self.goal = self.goal_region(self.goal_xy)
        return self.observe(ob)

    @staticmethod
    def observe(ob):
        """The task's state (..., 2) of observations (..., D): the point's (x, y)."""
        return np.asarray(ob, np.float64)[..., :2]

    def episode_goal(self, env=None):
        return self.goal

    def goal_region(self, xy):
        """The success region around goal ``xy``: within the goal tolerance (a circle)."""
        r = self.goal_tolerance
        c = np.asarray(xy, np.float64)
        return Region(self.space, {"x": (c[0] - r, c[0] + r), "y": (c[1] - r, c[1] + r)},
                      predicate=lambda S: ((S[:, :2] - c) ** 2).sum(1) <= r * r,
                      name=f"within {r:g} of ({c[0]:.2f}, {c[1]:.2f})")

    def step(self, env, u):
        with self._random:   # a teleporter's outcome: the episode's own stream
            ob, r, term, trunc, info = env.step(np.asarray(u, np.float32))
        return self.observe(ob), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success", False))

    def dt(self, env=None):
        return self._dt
