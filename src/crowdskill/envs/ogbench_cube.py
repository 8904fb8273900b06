"""OGBench's cube-single manipulation environment as a crowdskill task, in two phases.

The observation is 28-D: joint positions (6) and velocities (6); the effector's position
(m, less (0.425, 0, 0), times 10), its yaw as cos and sin, the gripper's opening (times
3) and contact; the cube's position (scaled like the effector's), quaternion (4) and yaw
as cos and sin. The control is the arm's 5-D relative command in [-1, 1]. Success is the
environment's own ``info["success"]``: the cube within 0.04 m (0.4 observation units) of
the task's target. The goal a policy may use is ``info["goal"]`` from the reset, a full
28-D observation of the scene at the goal, taken after two settling steps; its cube
position is the target to within the settling's motion (the test checks the region
against the success flag).

Two ways to the task's phases (``phases``):

- ``"data"`` (the default): the state is the observation as the environment lays it
  out (:func:`layout`, 14-D: the effector's and the cube's, each yaw one angle), and
  the phases and each phase's state are found in the dataset by
  :class:`~crowdskill.phase_finder.PhaseFinder`, which knows only that the goal is on
  the cube's position (:meth:`CubeTask.fit_phases`).
- ``"hand"``, reported beside it: the state is 10 features of the observation (:func:`features`), and the
  task is two skills written down here, each with its own library (docs/design.md,
  "Two phases, each its own library"; task knowledge, given to the method as its
  features are):

- *reach*: the effector less the cube, as ``asinh(rel / 1 cm)`` (fine near the cube,
  where a grasp needs millimetres, coarse far from it), the yaw between gripper and cube
  as cos and sin of 4x (the cube looks the same every quarter turn), the gripper's
  opening and contact, and the cube's height. Its cells do not depend on where the cube
  lies, so every pick in the data lands in the same cells. Its goal: held and lifted.
- *carry*: the cube's position (its cells twice as fine along it), the gripper's
  opening and contact. Its goal: the episode's.
- The phase is *carry* once the gripper touches the cube with the cube off the table,
  and stays so while the contact lasts (lowering the cube onto a target on the table
  is part of the carry).
"""
from __future__ import annotations

import numpy as np

from ..goals import Region
from ..phase_finder import PhaseFinder
from ..phases import Phase, Phases, subspace
from ..space import StateSpace
from .ogbench import SeededGlobalRandom, make_env, spec

GOAL_TOLERANCE = 0.4   # 0.04 m in observation units
REL_SCALE = 0.1        # asinh(rel / 1 cm), in observation units (m x 10)
HELD = 0.5             # the gripper's contact (0-1) that means "holding"
CARRIED = 0.45         # cube height that starts a carry: 2.5 cm above rest (0.2)
LIFTED = 0.6           # the reach's goal: 4 cm above rest
CUBE_WEIGHT = 2.0      # carry cells twice as fine along the cube's position

NAMES = ("rel_x", "rel_y", "rel_z", "cos4_yaw", "sin4_yaw", "gripper_opening",
         "gripper_contact", "cube_x", "cube_y", "cube_z")
# ranges in observation units (rel: of the effector less the cube, before asinh)
_REL = ((-5.0, 5.0), (-8.0, 8.0), (-1.0, 4.0))
_OTHER = ((-1.0, 1.0), (-1.0, 1.0), (0.0, 3.0), (0.0, 1.0), (-2.5, 2.5), (-4.0, 4.0),
          (-0.5, 4.0))
REACH = ("rel_x", "rel_y", "rel_z", "cos4_yaw", "sin4_yaw", "gripper_opening",
         "gripper_contact", "cube_z")
CARRY = ("cube_x", "cube_y", "cube_z", "gripper_opening", "gripper_contact")


# the observation as the environment lays it out, each (cos, sin) pair one angle, less
# the arm's joints: the control moves the effector in Cartesian space (dx, dy, dz, dyaw,
# dgrip), so the effector's pose stands for the arm
LAYOUT = ("eff_x", "eff_y", "eff_z", "eff_yaw", "gripper_opening", "gripper_contact",
          "cube_x", "cube_y", "cube_z", "cube_qw", "cube_qx", "cube_qy", "cube_qz", "cube_yaw")
_POSITION = ((-2.5, 2.5), (-4.0, 4.0), (-0.5, 4.0))   # effector's and cube's, as above


def layout(obs):
    """The observation (..., 28) as :data:`LAYOUT` (..., 14): the effector's and the
    cube's, the yaws' cos and sin as angles (rad), the rest as observed."""
    O = np.asarray(obs, np.float64)
    return np.concatenate([O[..., 12:15], np.arctan2(O[..., 16], O[..., 15])[..., None],
                           O[..., 17:26], np.arctan2(O[..., 27], O[..., 26])[..., None]],
                          axis=-1)


def layout_space():
    """The space of :data:`LAYOUT`: positions in observation units, the gripper's
    opening and contact, the cube's quaternion; the yaws periodic."""
    bounds = (list(_POSITION) + [(-np.pi, np.pi), (0.0, 3.0), (0.0, 1.0)] + list(_POSITION)
              + [(-1.0, 1.0)] * 4 + [(-np.pi, np.pi)])
    b = np.array(bounds)
    return StateSpace(LAYOUT, b[:, 0], b[:, 1], periodic=("eff_yaw", "cube_yaw"))


def features(obs):
    """The task's state (..., 10) of observations (..., 28), in :data:`NAMES` order."""
    O = np.asarray(obs, np.float64)
    rel = np.arcsinh((O[..., 12:15] - O[..., 19:22]) / REL_SCALE)
    d = np.arctan2(O[..., 16], O[..., 15]) - np.arctan2(O[..., 27], O[..., 26])
    return np.concatenate([rel, np.cos(4 * d)[..., None], np.sin(4 * d)[..., None],
                           O[..., 17:19], O[..., 19:22]], axis=-1)


def state_space():
    """The task's space over :data:`NAMES`: rel as asinh(observation units / REL_SCALE),
    the rest in observation units (the cube's position m x 10, less (0.425, 0, 0))."""
    rel = np.arcsinh(np.array(_REL) / REL_SCALE)
    bounds = np.vstack([rel, np.array(_OTHER)])
    return StateSpace(NAMES, bounds[:, 0], bounds[:, 1])


def hand_phases(space):
    """Reach, then carry (the module's docstring), on the task's ``space``."""
    reach = subspace(space, REACH)
    k = reach.names.index("gripper_contact"), reach.names.index("cube_z")
    lifted = Region(reach, predicate=lambda S: (S[:, k[0]] >= HELD) & (S[:, k[1]] >= LIFTED),
                    name="held and lifted", dims=("gripper_contact", "cube_z"))
    carry = subspace(space, CARRY, {n: CUBE_WEIGHT for n in ("cube_x", "cube_y", "cube_z")})
    i, j = space.names.index("gripper_contact"), space.names.index("cube_z")

    def select(state, previous):
        held = state[i] >= HELD and (state[j] >= CARRIED or previous == "carry")
        return "carry" if held else "reach"
    return Phases(space, [Phase("reach", reach, goal=lifted), Phase("carry", carry)], select)


class CubeTask:
    """A cube play dataset's environment as an evaluation task (the harness's task
    protocol, :mod:`crowdskill.evaluation.episodes`). A start is a task id (1-5, the
    official evaluation tasks) or ``{"init_xyzs", "goal_xyzs"}`` in metres (tasks of our
    own drawing); ``episode_goal(env)`` is the goal the last reset gave, as a
    :class:`Region` over the cube's position. ``phases="data"``: found in the
    demonstrations (:meth:`fit_phases`); ``"hand"``: reach, then carry."""

    goal_dims = ("cube_x", "cube_y", "cube_z")
    maze_map = None
    PHASES = ("data", "hand")

    def __init__(self, dataset, phases="data"):
        if phases not in self.PHASES:
            raise ValueError(f"phases must be one of {self.PHASES}, got {phases!r}")
        self.dataset = dataset
        self.spec = spec(dataset)
        self.phase_source = phases
        self.space = layout_space() if phases == "data" else state_space()
        self.phases = None if phases == "data" else hand_phases(self.space)
        self.phase_report = None
        self._phases_of = None   # the demonstrations the phases were found in
        self.controls = StateSpace(["dx", "dy", "dz", "dyaw", "dgrip"], [-1.0] * 5, [1.0] * 5)
        env = make_env(self.spec.env_id)
        self.max_steps = int(env.spec.max_episode_steps)
        self._dt = float(env.unwrapped.control_timestep())
        env.close()
        self.goal = None

    def make_env(self):
        return make_env(self.spec.env_id)

    def reset(self, env, start, seed=None):
        opts = ({"task_id": int(start)} if np.isscalar(start) else
                {"task_info": {k: np.asarray(v, np.float64) for k, v in start.items()}})
        # The goal observation is taken after two random settling steps that sample a
        # fresh, unseeded action space (OGBench builds one per access): its arm part
        # varies between runs; the cube's position, all the goal region uses, barely.
        with SeededGlobalRandom(seed):
            ob, info = env.reset(seed=seed, options=opts)
        self.goal = self.goal_region(np.asarray(info["goal"], np.float64)[19:22])
        return self.observe(ob)

    def fit_phases(self, demos):
        """With ``phases="data"``, the phases of ``demos`` (in this task's state):
        :class:`~crowdskill.phase_finder.PhaseFinder` on the goal's dimensions; sets
        ``phases`` and ``phase_report`` (what was found). The hand-written ones stay;
        the same ``demos`` again (each library built from them calls this) are not
        searched again."""
        if self.phase_source == "data" and demos is not self._phases_of:
            finder = PhaseFinder(self.goal_dims).fit(self.space, demos)
            self.phases, self.phase_report = finder.phases_, finder.report_
            self._phases_of = demos
        return self

    def observe(self, ob):
        """The task's state of observations (..., 28): :func:`layout` (data phases) or
        :func:`features` (the hand-written ones)."""
        return layout(ob) if self.phase_source == "data" else features(ob)

    def episode_goal(self, env=None):
        return self.goal

    def goal_region(self, cube_xyz):
        """The success region: the cube within the tolerance of ``cube_xyz`` (observation
        units), whatever the arm does."""
        c = np.asarray(cube_xyz, np.float64)
        r = GOAL_TOLERANCE
        cols = [self.space.names.index(n) for n in self.goal_dims]
        return Region(self.space, {n: (v - r, v + r) for n, v in zip(self.goal_dims, c)},
                      predicate=lambda S: ((S[:, cols] - c) ** 2).sum(1) <= r * r,
                      dims=self.goal_dims,
                      name=f"cube within {r:g} of ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f})")

    def step(self, env, u):
        ob, r, term, trunc, info = env.step(np.asarray(u, np.float32))
        return self.observe(ob), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success", False))

    def dt(self, env=None):
        return self._dt
