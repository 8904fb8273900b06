"""A user's task: MountainCarContinuous-v0 from a crowd that mostly fails.

    crowdskill eval gym --task examples/mountain_car.py:task --json out.json

Written as a user would write it, against crowdskill's public API only (the protocol is
in ``docs/gym-protocol.md``). The environment has no ``dt`` attribute: the task's time
step is then 1 / ``metadata["render_fps"]``.

- State: position [-1.2, 0.6], velocity [-0.07, 0.07]; control: force [-1, 1].
- Goal: position >= 0.45 (the flag; the environment terminates there when moving
  right). Success: some state of the episode at the flag.
- Demonstration starts: the environment's own (position -0.6 ... -0.4, at rest).
  Evaluation starts: position -1.1 ... 0.3, velocity ±0.03, outside that box.
- The crowd: 10 mentors x 5 demonstrations. The skill is to pump energy (push the way
  the car moves). 3 pumpers (noise, delay) give up after 40-120 steps; 2 weak pumpers
  (gain 0.3-0.5) give up after 100-250; 3 pushers push right whatever happens (the car
  cannot climb from the valley); 2 mentors pump the wrong way at low speed (push
  against the motion when |v| < 0.02), so the car never swings.
"""
import numpy as np

from crowdskill.envs.gym_tasks import GymTask, TaskDescription, reached
from crowdskill.goals import Region
from crowdskill.mentors.gym_crowds import Mentor, scripted_crowd
from crowdskill.space import StateSpace


def _set_state(env, s):
    env.unwrapped.state = np.array(s, np.float64)


def demo_start(rng):
    return np.array([rng.uniform(-0.6, -0.4), 0.0])


def eval_start(rng):
    while True:
        s = np.array([rng.uniform(-1.1, 0.3), rng.uniform(-0.03, 0.03)])
        if not (-0.6 <= s[0] <= -0.4 and abs(s[1]) < 0.005):
            return s


def pump(gain=1.0, wrong_below=0.0):
    def strategy(s):
        v = s[1]
        u = gain * (np.sign(v) if v != 0 else 1.0)
        return np.array([-u if abs(v) < wrong_below else u])
    return strategy


def task():
    space = StateSpace(["position", "velocity"], [-1.2, -0.07], [0.6, 0.07], units=["", ""])
    controls = StateSpace(["force"], [-1.0], [1.0])
    goal = Region(space, {"position": (0.45, 0.6)}, name="at the flag")
    gym_task = GymTask("MountainCarContinuous-v0", space, controls, goal,
                       success=reached(goal), set_state=_set_state)

    def crowd(seed):
        rng = np.random.default_rng(seed)
        mentors = []
        for i in range(3):
            mentors.append(Mentor(f"pumper-{i}", pump(rng.uniform(0.7, 1.0)),
                                  noise=rng.uniform(0.1, 0.3), delay=int(rng.integers(0, 4)),
                                  quit_after=lambda r: int(r.integers(40, 121)), rng=rng))
        for i in range(2):
            mentors.append(Mentor(f"weak-{i}", pump(rng.uniform(0.3, 0.5)),
                                  noise=rng.uniform(0.1, 0.2),
                                  quit_after=lambda r: int(r.integers(100, 251)), rng=rng))
        for i in range(3):
            mentors.append(Mentor(f"pusher-{i}", lambda s, g=rng.uniform(0.6, 1.0): np.array([g]),
                                  noise=rng.uniform(0.1, 0.3), rng=rng))
        for i in range(2):
            mentors.append(Mentor(f"wrong-{i}", pump(rng.uniform(0.7, 1.0), wrong_below=0.02),
                                  noise=rng.uniform(0.1, 0.2), rng=rng))
        return scripted_crowd(gym_task, mentors, demo_start, rng, per_mentor=5)

    return TaskDescription(gym_task, crowd=crowd, starts=eval_start,
                           name="MountainCarContinuous-v0", crowd_name="quitting")
