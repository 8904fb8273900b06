"""The bottle puzzle (paper §5) in MuJoCo, with the Gymnasium API.

An L-shaped tool, driven by forces on three slide joints and torques on three hinge
joints at its corner, must fish a ball out of a fixed bottle whose neck is too narrow
for the tool and the ball side by side unless the tool is nearly upright. The model is
``assets/bottle.xml``; this module only reads and writes its state.

State (12-D): tool corner position (x, y, z) [m], tool angles (rx, ry, rz) [rad] (the
hinges, applied in that order; rz turns the foot about the rod), ball position (x, y, z)
[m] and ball velocity (vx, vy, vz) [m/s]. Control (6-D): forces on the slides [N] and
torques on the hinges [N m], gravity compensated.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from ..goals import Region
from ..space import StateSpace, wrap_angle

XML = Path(__file__).with_name("assets") / "bottle.xml"
NECK_TOP = 0.230
BALL_R = 0.015
STATE_NAMES = ["tool_x", "tool_y", "tool_z", "tool_rx", "tool_ry", "tool_rz",
               "ball_x", "ball_y", "ball_z", "ball_vx", "ball_vy", "ball_vz"]
CONTROL_NAMES = ["fx", "fy", "fz", "mx", "my", "mz"]


def state_space(frame="world"):
    """The 12-D state space. In the tool frame the yaw still is the sixth coordinate
    but, the puzzle being symmetric about the bottle's axis, it gets a range so wide that
    it does not count in distances."""
    yaw = (-np.pi, np.pi) if frame == "world" else (-200.0, 200.0)
    return StateSpace(STATE_NAMES,
                      [-0.12, -0.12, -0.02, -1.2, -1.2, yaw[0], -0.12, -0.12, 0.0, -2, -2, -2],
                      [0.12, 0.12, 0.45, 1.2, 1.2, yaw[1], 0.12, 0.12, 0.5, 2, 2, 2],
                      units=["m"] * 3 + ["rad"] * 3 + ["m"] * 3 + ["m/s"] * 3,
                      periodic=["tool_rz"] if frame == "world" else [], tolerance=0.02)


def _rot(xy, a):
    c, s = np.cos(a), np.sin(a)
    return np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def to_tool_frame(s):
    """A world state seen from the tool: horizontal vectors (tool position, tilt, ball
    position and velocity) turned by minus the tool's yaw, so the foot points along +x.
    The yaw itself is kept (unwrapped) as the sixth coordinate."""
    s = np.array(s, np.float64)
    a = -s[5]
    for i in (0, 3, 6, 9):
        s[i:i + 2] = _rot(s[i:i + 2], a)
    return s


def from_tool_frame(s):
    s = np.array(s, np.float64)
    a = s[5]
    for i in (0, 3, 6, 9):
        s[i:i + 2] = _rot(s[i:i + 2], a)
    s[5] = wrap_angle(s[5])
    return s


def control_to_world(u, yaw):
    u = np.array(u, np.float64)
    u[0:2] = _rot(u[0:2], yaw)
    u[3:5] = _rot(u[3:5], yaw)
    return u


def control_to_tool(u, yaw):
    return control_to_world(u, -yaw)


def control_space(model=None):
    m = model or mujoco.MjModel.from_xml_path(str(XML))
    r = m.actuator_ctrlrange
    return StateSpace(CONTROL_NAMES, r[:, 0], r[:, 1], units=["N"] * 3 + ["N m"] * 3)


def goal_region(frame="world"):
    """Success: the ball out of the bottle, above the mouth (within 5 cm of the axis;
    that it rests on the tool the environment checks)."""
    sp = state_space(frame)
    return Region(sp, {"ball_z": (NECK_TOP + BALL_R + 0.01, 0.5)},
                  predicate=lambda S: np.hypot(S[:, 6], S[:, 7]) < 0.05,
                  name="ball above the mouth", dims=("ball_x", "ball_y", "ball_z"))


class BottlePuzzleEnv(gym.Env):
    """``BottlePuzzle-v0``. ``reset(options={"state": s})`` starts from a 12-D state
    (the tool's and the ball's velocities start at zero apart from the ball velocity
    given); without options the keyframe "start" is used. An episode terminates in a
    terminal state: success (the ball above the mouth, touching the tool, slower than
    0.1 m/s for ``hold_seconds``) or the ball lost (out of the scene); ``info["success"]``
    says which. It is truncated (a time limit) after ``max_seconds``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, control_hz=50, max_seconds=25.0, hold_seconds=0.5, render_mode=None,
                 width=480, height=480, frame="world"):
        if frame not in ("world", "tool"):
            raise ValueError("frame must be 'world' or 'tool'")
        self.frame = frame
        self.model = mujoco.MjModel.from_xml_path(str(XML))
        self.data = mujoco.MjData(self.model)
        self.n_sub = int(round(1.0 / (control_hz * self.model.opt.timestep)))
        self.dt = self.n_sub * self.model.opt.timestep
        self.max_steps = int(round(max_seconds / self.dt))
        self.hold_steps = int(round(hold_seconds / self.dt))
        self.render_mode = render_mode
        self._size = (height, width)
        self._renderer = None
        m = self.model
        self._qtool = np.array([m.joint(n).qposadr[0] for n in ("tx", "ty", "tz", "rx", "ry", "rz")])
        self._vtool = np.array([m.joint(n).dofadr[0] for n in ("tx", "ty", "tz", "rx", "ry", "rz")])
        self._qball = m.joint("ball").qposadr[0]
        self._vball = m.joint("ball").dofadr[0]
        self._ball_geom = m.geom("ball").id
        self._tool_geoms = {m.geom("rod").id, m.geom("foot").id}
        self.space = state_space(frame)
        self.controls = control_space(m)
        lo, hi = self.space.low.astype(np.float32), self.space.high.astype(np.float32)
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self.action_space = spaces.Box(self.controls.low.astype(np.float32),
                                       self.controls.high.astype(np.float32), dtype=np.float32)
        self._steps = self._held = 0

    # -- state -------------------------------------------------------------------------
    def get_state(self):
        d = self.data
        q = d.qpos
        return np.concatenate([q[self._qtool], q[self._qball:self._qball + 3],
                               d.qvel[self._vball:self._vball + 3]])

    def observe(self):
        """The state in this environment's frame (what observations and demonstrations
        hold)."""
        s = self.get_state()
        return to_tool_frame(s) if self.frame == "tool" else s

    def set_state(self, s):
        """Set the world state (12-D)."""
        s = np.asarray(s, np.float64)
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[self._qtool] = s[:6]
        d.qpos[self._qball:self._qball + 3] = s[6:9]
        d.qpos[self._qball + 3:self._qball + 7] = [1, 0, 0, 0]
        d.qvel[self._vball:self._vball + 3] = s[9:12]
        mujoco.mj_forward(self.model, d)

    def ball_on_tool(self):
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {c.geom1, c.geom2}
            if self._ball_geom in pair and pair & self._tool_geoms:
                return True
        return False

    def solved(self, state=None):
        s = self.get_state() if state is None else state
        return bool(goal_region().contains(s)[0] and self.ball_on_tool()
                    and np.linalg.norm(s[9:12]) < 0.1)

    def to_frame(self, world_state):
        return to_tool_frame(world_state) if self.frame == "tool" else np.asarray(world_state)

    # -- Gymnasium ---------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "state" in options:  # given in the world frame
            self.set_state(options["state"])
        else:
            mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("start").id)
            mujoco.mj_forward(self.model, self.data)
        self._steps = self._held = 0
        return self.observe().astype(np.float32), {}

    def step(self, action):
        """``action``: forces and torques, in this environment's frame."""
        a = np.asarray(action, np.float64)
        if self.frame == "tool":
            a = control_to_world(a, self.data.qpos[self._qtool[5]])
        a = np.clip(a, self.controls.low, self.controls.high)
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=self.n_sub)
        self._steps += 1
        s = self.get_state()
        self._held = self._held + 1 if self.solved(s) else 0
        success = self._held >= self.hold_steps
        lost = bool(s[8] < 0.0 or np.abs(s[6:8]).max() > 0.3)  # the ball left the scene
        reward = 1.0 if success else -0.01
        terminated = bool(success or lost)
        truncated = bool(not terminated and self._steps >= self.max_steps)
        return (self.observe().astype(np.float32), reward, terminated, truncated,
                {"success": bool(success), "solved": bool(success), "lost": lost})

    def render(self):
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._size)
        self._renderer.update_scene(self.data, camera="side")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class BottleTask:
    """The bottle puzzle as an evaluation task (see :mod:`crowdskill.evaluation.episodes`):
    episodes start from world states, states are seen in the environment's frame, and
    success is ``info["success"]`` at the end."""

    def __init__(self, frame="tool", render=False):
        self.frame, self.render = frame, render
        self.space, self.controls = state_space(frame), control_space()
        self.goal = goal_region(frame)
        self.max_steps = BottlePuzzleEnv().max_steps

    def make_env(self):
        if self.render:
            return BottlePuzzleEnv(render_mode="rgb_array", width=320, height=320, frame=self.frame)
        return BottlePuzzleEnv(frame=self.frame)

    def reset(self, env, start, seed=None):
        env.reset(seed=seed, options={"state": start})
        return env.observe()

    def step(self, env, u):
        _, r, term, trunc, info = env.step(u)
        return env.observe(), r, term, trunc, info

    @staticmethod
    def success(states, terminated, truncated, info):
        return bool(info.get("success", False))

    @staticmethod
    def dt(env):
        return env.dt
