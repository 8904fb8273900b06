"""A user's task: InvertedDoublePendulum-v5 (6-D balancing) from a noisy crowd.

    crowdskill eval gym --task examples/double_pendulum.py:task --json out.json

Written as a user would write it, against crowdskill's public API only (the protocol is
in ``docs/gym-protocol.md``).

- State (6-D): cart x [m], the two hinge angles θ1, θ2 [rad] and their velocities, read
  from the observation (angles from their sines and cosines); set with ``set_state``.
  Control: the cart force [-1, 1].
- Goal: both links near upright (|θ1|, |θ2| < 0.05), the cart within ±0.5. Success:
  1000 steps without the environment's termination (the tip falls below y = 1).
- Demonstration starts: cart ±0.1, angles ±0.05, velocities ±0.1. Evaluation starts:
  cart ±0.3, angles ±0.1, velocities ±0.3, outside that box.
- The expert: a discrete LQR on a finite-difference linearisation of the simulator
  (Q = diag(1, 10, 10, 1, 1, 1), R = 1); from the evaluation starts it balances 20/20.
- The crowd: 10 mentors x 5 demonstrations, each the expert with a biased gain
  (0.7-1.4), action noise (2-12 % of the force range), a reaction delay (0-1 steps)
  and, with probability 0.5, giving up (zero force) at a random step.
"""
import numpy as np

from crowdskill.envs.gym_tasks import GymTask, TaskDescription, survived
from crowdskill.goals import Region
from crowdskill.mentors.gym_crowds import Mentor, mujoco_lqr, scripted_crowd
from crowdskill.space import StateSpace

def lqr_gain():
    return mujoco_lqr("InvertedDoublePendulum-v5", np.diag([1.0, 10, 10, 1, 1, 1]), [[1.0]],
                      eps=1e-5)[0]


def expert(s, gain=1.0):
    return np.array([np.clip(-gain * lqr_gain() @ s, -1.0, 1.0)])


def obs_to_state(o):
    return np.array([o[0], np.arctan2(o[1], o[3]), np.arctan2(o[2], o[4]), o[5], o[6], o[7]])


def set_state(env, s):
    env.unwrapped.set_state(np.asarray(s[:3], np.float64), np.asarray(s[3:], np.float64))


def demo_start(rng):
    return rng.uniform(-1, 1, 6) * np.array([0.1, 0.05, 0.05, 0.1, 0.1, 0.1])


def eval_start(rng):
    while True:
        s = rng.uniform(-1, 1, 6) * np.array([0.3, 0.1, 0.1, 0.3, 0.3, 0.3])
        if not np.all(np.abs(s) < [0.1, 0.05, 0.05, 0.1, 0.1, 0.1]):
            return s


def task():
    space = StateSpace(["x", "theta1", "theta2", "x_dot", "theta1_dot", "theta2_dot"],
                       [-1.0, -0.5, -0.5, -3.0, -6.0, -10.0], [1.0, 0.5, 0.5, 3.0, 6.0, 10.0],
                       units=["m", "rad", "rad", "m/s", "rad/s", "rad/s"], tolerance=1.0)
    controls = StateSpace(["force"], [-1.0], [1.0])
    goal = Region(space, {"x": (-0.5, 0.5), "theta1": (-0.05, 0.05), "theta2": (-0.05, 0.05)},
                  name="upright")
    gym_task = GymTask("InvertedDoublePendulum-v5", space, controls, goal,
                       success=survived(1000), max_steps=1000, obs_to_state=obs_to_state,
                       set_state=set_state)

    def crowd(seed):
        rng = np.random.default_rng(seed)
        mentors = []
        for i in range(10):
            g = rng.uniform(0.7, 1.4)
            mentors.append(Mentor(f"noisy-{i}", lambda s, g=g: expert(s, g),
                                  noise=rng.uniform(0.02, 0.12), delay=int(rng.integers(0, 2)),
                                  quit_after=int(rng.integers(250, 1000))
                                  if rng.random() < 0.5 else None, rng=rng))
        return scripted_crowd(gym_task, mentors, demo_start, rng, per_mentor=5)

    return TaskDescription(gym_task, crowd=crowd, starts=eval_start,
                           name="InvertedDoublePendulum-v5", crowd_name="noisy")
