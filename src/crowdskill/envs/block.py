"""A force-controlled block on a line: the paper's Fig. 2 example."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..space import StateSpace


class BlockEnv(gym.Env):
    """A block of mass ``mass`` (kg) pushed along a line by a force F (N).

    State ``[x (m), v (m/s)]``, x in [0, 1] with end stops, v in [-1, 1]; control
    ``[F]`` in [-max_force, max_force]. Viscous and Coulomb friction, with the viscous
    coefficient drawn per episode (``friction_spread``), so replaying a recorded control
    sequence drifts from the recorded states. ``reset(options={"state": s, "goal": g})``
    sets the start and an optional goal state; the episode terminates when the state is
    within ``goal_tolerance`` (x in m, v in m/s) of the goal.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, mass=1.0, dt=0.05, viscous=0.8, coulomb=0.1, friction_spread=0.25,
                 max_force=2.0, max_steps=400, goal_tolerance=(0.03, 0.05), render_mode=None):
        self.mass, self.dt = float(mass), float(dt)
        self.viscous0, self.coulomb = float(viscous), float(coulomb)
        self.friction_spread = float(friction_spread)
        self.max_force = float(max_force)
        self.max_steps = int(max_steps)
        self.goal_tolerance = np.asarray(goal_tolerance, np.float64)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(np.array([0.0, -1.0], np.float32),
                                            np.array([1.0, 1.0], np.float32))
        self.action_space = spaces.Box(-self.max_force, self.max_force, (1,), np.float32)
        self.state = np.zeros(2)
        self.goal = None
        self.viscous = self.viscous0
        self._steps = 0

    @staticmethod
    def state_space():
        return StateSpace(["x", "v"], [0.0, -1.0], [1.0, 1.0], units=["m", "m/s"])

    def control_space(self):
        return StateSpace(["F"], [-self.max_force], [self.max_force], units=["N"])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "state" in options:
            self.state = np.asarray(options["state"], np.float64).copy()
        else:
            self.state = np.array([self.np_random.uniform(0.1, 0.9), 0.0])
        self.goal = None if options.get("goal") is None else np.asarray(options["goal"], np.float64)
        self.viscous = self.viscous0 * (1 + self.friction_spread * self.np_random.uniform(-1, 1))
        self._steps = 0
        return self._obs(), {"viscous": self.viscous}

    def _obs(self):
        return self.state.astype(np.float32)

    def step(self, action):
        F = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -self.max_force,
                          self.max_force))
        x, v = self.state
        n_sub = 5
        h = self.dt / n_sub
        for _ in range(n_sub):
            fric = -self.viscous * v - self.coulomb * np.tanh(v / 0.01)
            v += h * (F + fric) / self.mass
            x += h * v
            if x < 0.0 or x > 1.0:  # end stops: inelastic
                x = min(max(x, 0.0), 1.0)
                v = 0.0
        v = float(np.clip(v, -1.0, 1.0))
        self.state = np.array([x, v])
        self._steps += 1
        reached = self.goal is not None and bool(
            np.all(np.abs(self.state - self.goal) <= self.goal_tolerance))
        reward = 0.0 if self.goal is None else -float(np.abs(self.state - self.goal).sum())
        truncated = self._steps >= self.max_steps
        return self._obs(), reward, reached, truncated and not reached, {
            "reached": reached, "success": reached}

    def render(self):
        img = np.full((60, 400, 3), 255, np.uint8)
        img[40:42, :] = 0
        px = int(self.state[0] * 380) + 10
        img[20:40, px - 8:px + 8] = (200, 60, 40)
        if self.goal is not None:
            gx = int(self.goal[0] * 380) + 10
            img[15:45, gx] = (40, 160, 40)
        return img
