"""Scripted mentors for the bottle puzzle.

The expert is a waypoint controller in joint space (proportional control; the joints'
own damping does the rest, since extra controller damping at 50 Hz destabilises the
light tool). Its phases, from the feasibility probe: turn the foot toward the ball,
insert the tool through the neck, put the foot on the floor inside the ball, push toward
the wall so the foot's edge wedges under the ball, tilt the tip up so the ball rolls onto
the foot into the corner, move under the neck, and lift while rolling the tool sideways
against the ball's offset so that it does not fall off the 12 mm foot.
"""
from __future__ import annotations

import numpy as np

from ..space import wrap_angle

KP = np.array([250.0, 250.0, 250.0, 2.5, 2.5, 0.08])
FOOT = 0.035
BALL_R = 0.015
NECK_R = 0.028
SPEED = np.array([0.15, 0.15, 0.15, 1.0, 1.0, 2.0])  # how fast the set point moves, per s
CARRY = np.array([0.02, 0.02, 0.15, 1.0, 1.0, 2.0])  # ... while the ball is on the foot


def tool_axes(angles):
    """Foot axis, lateral axis and rod axis of the tool (world frame) for hinge angles
    (rx, ry, rz), applied in that order."""
    rx, ry, rz = angles
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    R = Rx @ Ry @ Rz
    return R[:, 0], R[:, 1], R[:, 2]


class BottleExpert:
    """Phase machine over the (sensed) 12-D state; ``__call__(state) -> control``.

    Parameters shape the strategy: ``tilt`` (rad) of the tip during the scoop,
    ``lift_speed`` (m/s), ``balance`` gains (rad per m of lateral ball offset, and per
    m/s), ``push`` (how far past the ball's contact point the tip is pushed, m);
    ``gain`` scales the proportional gains.
    """

    def __init__(self, tilt=0.10, tilt_carry=0.02, lift_speed=0.05, balance=(6.0, 1.2),
                 push=0.006, wedge_seconds=0.8, gain=1.0):
        self.kp = KP * gain
        self.tilt, self.tilt_carry = tilt, tilt_carry
        self.lift_speed, self.push = lift_speed, push
        self.kb, self.kbd = balance
        self.wedge_seconds = wedge_seconds
        self.reset()

    def reset(self):
        self.phase = "align"
        self.t_phase = 0.0
        self.phi = None
        self.z_lift = None
        self.setpoint = None

    @staticmethod
    def _tilt_limit(alpha, corner_r, z):
        """The most the tip can be raised before the rod touches the neck (the rod leans
        back by alpha over the height from the corner to the neck's middle)."""
        room = NECK_R - 0.006 + corner_r
        return float(np.clip(alpha, 0.0, max(room, 0.0) / max(0.205 - z, 0.02)))

    def _target(self, corner_r, z, alpha=0.0, beta=0.0):
        ur = np.array([np.cos(self.phi), np.sin(self.phi)])
        ut = np.array([-np.sin(self.phi), np.cos(self.phi)])
        xy = corner_r * ur
        rx = alpha * np.sin(self.phi) + beta * np.cos(self.phi)
        ry = -alpha * np.cos(self.phi) + beta * np.sin(self.phi)
        return np.array([xy[0], xy[1], z, rx, ry, self.phi]), ur, ut

    def __call__(self, s, dt=0.02):
        tool, ball, bv = s[:6], s[6:9], s[9:12]
        if self.phi is None:
            self.phi = float(np.arctan2(ball[1], ball[0]))
        ur = np.array([np.cos(self.phi), np.sin(self.phi)])
        foot, lateral, _ = tool_axes(tool[3:6])
        rel = ball - tool[:3]
        along, across = rel @ foot, rel @ lateral
        v_across = bv @ lateral
        speed = float(np.linalg.norm(bv))
        ball_r = float(np.hypot(*ball[:2]))
        on_foot = 0.0 < along < FOOT and ball[2] - tool[2] > BALL_R
        self.t_phase += dt
        ph = self.phase
        if ph == "align":
            q, _, _ = self._target(-0.0115, 0.30)
            if (np.abs(tool[:3] - q[:3]).max() < 0.005 and abs(wrap_angle(tool[5] - q[5])) < 0.05
                    and self.setpoint is not None and np.abs(self.setpoint[:3] - q[:3]).max() < 1e-3):
                self._next("insert")
        elif ph == "insert":
            q, _, _ = self._target(-0.0115, 0.02)
            if tool[2] < 0.022:
                self._next("floor")
        elif ph == "floor":
            r = ball_r - BALL_R * 0.6 - FOOT
            q, _, _ = self._target(r, 0.009)
            if abs(tool[:2] @ ur - r) < 0.003 and self.t_phase > 0.4:
                self._next("wedge")
                self.r_wedge = ball_r + self.push - FOOT
        elif ph == "wedge":
            frac = min(self.t_phase / self.wedge_seconds, 1.0)
            q, _, _ = self._target(self.r_wedge, 0.009, alpha=-0.03 + (self.tilt + 0.03) * frac)
            if (on_foot and speed < 0.05) or self.t_phase > 2.5 * self.wedge_seconds:
                self._next("scoop")
                self.r_scoop = float(tool[:2] @ ur)
        elif ph == "scoop":  # tip up (as far as the rod clears the neck): into the corner
            beta = self.kb * across + self.kbd * v_across
            r = tool[:2] @ ur
            q, _, _ = self._target(self.r_scoop, 0.012,
                                   alpha=self._tilt_limit(self.tilt, r, tool[2]), beta=beta)
            if (along < 0.023 and speed < 0.03) or self.t_phase > 4.0:
                self._next("lift")
                self.z_lift = float(tool[2])
                self.r_lift = float(r)
        else:  # lift; on the way, level the tip and shift so that tool and ball fit the neck
            self.z_lift = min(self.z_lift + self.lift_speed * dt, 0.27)
            f = float(np.clip((self.z_lift - 0.03) / 0.08, 0.0, 1.0))
            r = self.r_lift + (-0.016 - self.r_lift) * f
            beta = self.kb * across + self.kbd * v_across
            alpha = self._tilt_limit(self.tilt * (1 - f) + self.tilt_carry * f, tool[:2] @ ur,
                                     tool[2])
            q, _, _ = self._target(r, self.z_lift, alpha=alpha, beta=beta)
        if self.setpoint is None:
            self.setpoint = tool.copy()
        step = q - self.setpoint
        step[5] = wrap_angle(step[5])
        v = CARRY if self.phase in ("scoop", "centre", "lift") else SPEED
        self.setpoint = self.setpoint + np.clip(step, -v * dt, v * dt)
        err = self.setpoint - tool
        err[5] = wrap_angle(err[5])
        return self.kp * err

    def _next(self, phase):
        self.phase = phase
        self.t_phase = 0.0


class BottleMentor:
    """A non-expert mentor: the expert's strategy with this person's own skill.

    ``noise``: action noise (std, fraction of each limit); ``sensing``: std of the
    error in the ball position they perceive (m); ``delay``: reaction delay (control
    steps); ``patience``: seconds after which they give up; ``strategy``: parameters of
    :class:`BottleExpert` (tilt, lift speed, balance gains, push).
    """

    def __init__(self, name, noise=0.005, sensing=0.0, delay=0, patience=25.0,
                 strategy=None, seed=0):
        self.name, self.noise, self.sensing = name, noise, sensing
        self.delay, self.patience = int(delay), float(patience)
        self.strategy = dict(strategy or {})
        self.rng = np.random.default_rng(seed)

    def demonstrate(self, env, start, source="human", task="bottle"):
        from collections import deque

        from ..demonstrations import Demonstration
        from ..envs.bottle import control_to_tool
        env.reset(options={"state": start})
        expert = BottleExpert(**{"gain": 1.0 / (1.0 + 2.0 * self.delay), **self.strategy})
        seen = deque(maxlen=self.delay + 1)
        ts, xs, us = [], [], []
        limit = env.controls.high
        info = {}
        for k in range(min(env.max_steps, int(self.patience / env.dt))):
            s = env.get_state()
            obs = s.copy()
            obs[6:9] += self.sensing * self.rng.normal(size=3)
            seen.append(obs)
            u = expert(seen[0], env.dt) + self.noise * limit * self.rng.normal(size=6)
            u = np.clip(u, env.controls.low, env.controls.high)
            if env.frame == "tool":  # recorded, and applied, in the environment's frame
                u = control_to_tool(u, s[5])
            ts.append(k * env.dt)
            xs.append(env.to_frame(s))
            us.append(u)
            _, _, term, trunc, info = env.step(u)
            if term or trunc:
                break
        xs.append(env.observe())
        us.append(np.zeros(6))
        ts.append(len(ts) * env.dt)
        X = np.clip(env.space.wrap(np.array(xs)), env.space.low, env.space.high)
        U = np.clip(np.array(us), env.controls.low, env.controls.high)
        return Demonstration(np.array(ts), X, U, mentor=self.name, task=task,
                             source=source, outcome="success" if info.get("success") else "failure",
                             meta={"start": np.asarray(start).tolist()})


# Reaction delays (control steps of 20 ms) of a crowd's ten mentors: the same mix in
# every crowd (which mentor is which is drawn), because the delay decides a mentor's
# success more than any other skill and drawing it per mentor made crowds of very
# different skill (docs/design.md, "Crowds like the paper's, every seed").
DELAYS = (0, 1, 1, 2, 2, 2, 2, 2, 2, 2)


def crowd(seed=0):
    """Ten mentors, from careful to clumsy (the paper's ten non-experts): delays from
    ``DELAYS`` in a random order; strategy, action noise (0.2-1.2 % of the limits),
    error in perceiving the ball (0-2 mm) and patience (8-25 s) drawn uniformly."""
    rng = np.random.default_rng(seed)
    delays = rng.permutation(DELAYS)
    out = []
    for i in range(10):
        strategy = {"tilt": float(rng.uniform(0.07, 0.12)),
                    "lift_speed": float(rng.uniform(0.03, 0.09)),
                    "balance": (float(rng.uniform(3.0, 9.0)), float(rng.uniform(0.6, 1.6))),
                    "push": float(rng.uniform(0.003, 0.009))}
        out.append(BottleMentor(f"mentor-{i}", noise=float(rng.uniform(0.002, 0.012)),
                                sensing=float(rng.uniform(0.0, 0.002)),
                                delay=int(delays[i]),
                                patience=float(rng.uniform(8.0, 25.0)), strategy=strategy,
                                seed=int(rng.integers(1 << 30))))
    return out


def demo_start(rng):
    """A demonstration's start: the tool upright above the neck, the ball resting
    against the wall at a random place."""
    a = rng.uniform(-np.pi, np.pi)
    s = np.zeros(12)
    s[2] = 0.30
    s[5] = rng.uniform(-0.3, 0.3)
    s[6:9] = [0.045 * np.cos(a), 0.045 * np.sin(a), 0.026]
    return s


def beneath_start(rng):
    """The autonomous test's start, which no demonstration begins from: the tool already
    inside the bottle with its foot above the ball (horizontally within a foot length
    of it, not touching it), the ball beneath the tool against the wall."""
    a = rng.uniform(-np.pi, np.pi)
    s = np.zeros(12)
    rc = rng.uniform(0.011, 0.02)
    s[0:3] = [rc * np.cos(a), rc * np.sin(a), rng.uniform(0.048, 0.07)]
    s[5] = wrap_angle(a + rng.uniform(-0.3, 0.3))
    s[6:9] = [0.045 * np.cos(a), 0.045 * np.sin(a), 0.026]
    return s


def turned_start(rng):
    """The second, farther start family: as :func:`beneath_start`, but with the foot
    turned 0.35-0.7 rad (either way) from the ball's direction, so the tool must turn
    inside the bottle, which no mentor does (every mentor turns above the neck)."""
    s = beneath_start(rng)
    a = float(np.arctan2(s[7], s[6]))
    s[5] = wrap_angle(a + rng.choice([-1.0, 1.0]) * rng.uniform(0.35, 0.7))
    return s


def crowd_demonstrations(env, n=50, seed=0, progress=None):
    """The crowd's n demonstrations, mentors taking turns."""
    rng = np.random.default_rng(seed + 1)
    mentors = crowd(seed)
    out = []
    for k in range(n):
        out.append(mentors[k % len(mentors)].demonstrate(env, demo_start(rng)))
        if progress:
            progress(1)
    return out
