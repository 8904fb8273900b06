"""The task registry: what each built-in task declares, in one place.

A :class:`Task` names its state and control spaces, its goal, the parameters a library
for it starts from before it has data (``library_defaults``), and the teleoperation
session the web page drives, if any. The service and the jobs look tasks up here
(:func:`get` by name, :func:`for_space` by a library's state space); nothing else tests
a space's names or ranges to guess which task it is. Factories are called lazily, so
looking a task up loads no simulator.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Task:
    """``spaces() -> (states, controls)``; ``goal() -> state or Region`` (None: set per
    episode); ``library_defaults() -> dict`` of :class:`~crowdskill.library.KnowledgeLibrary`
    parameters (None: chosen from the data, :mod:`crowdskill.cells`); ``teleop``: the
    name (``"module:Class"``) of the teleoperation session the service builds with
    ``Class(rng)`` (:func:`crowdskill.service.teleop.session_for`), named, not imported,
    so that the registry does not depend on the service."""
    name: str
    spaces: Callable
    goal: Callable | None = None
    library_defaults: Callable | None = None
    teleop: str | None = None


class UnknownName(KeyError):
    """A name a person gave (a task, a dataset) that crowdskill does not know; the
    message says which names it does know. The command line prints it as one line."""

    def __str__(self):
        return str(self.args[0]) if self.args else ""


_TASKS: dict[str, Task] = {}


def register(task: Task):
    if task.name in _TASKS:
        raise ValueError(f"task {task.name!r} is registered already")
    _TASKS[task.name] = task
    return task


def get(name) -> Task:
    try:
        return _TASKS[name]
    except KeyError:
        raise UnknownName(f"no task {name!r} (registered: {', '.join(sorted(_TASKS))})") from None


def names(with_library_defaults=False):
    return sorted(n for n, t in _TASKS.items()
                  if not with_library_defaults or t.library_defaults is not None)


def for_space(space):
    """The registered task whose state space equals ``space`` (names, ranges, units,
    periodicity), or None."""
    for t in _TASKS.values():
        if t.spaces()[0] == space:
            return t
    return None


# -- the built-in tasks ------------------------------------------------------------------
def _block_spaces():
    from .envs.block import BlockEnv
    env = BlockEnv()
    return env.state_space(), env.control_space()


def _bottle_spaces():
    from .envs.bottle import control_space, state_space
    from .jobs.bottle_methods import FRAME
    return state_space(FRAME), control_space()


def _bottle_goal():
    from .envs.bottle import goal_region
    from .jobs.bottle_methods import FRAME
    return goal_region(FRAME)


def _bottle_defaults():
    from .jobs.bottle_methods import empty_library_params
    return empty_library_params()


def _gym(env_id):
    def spaces():
        from .envs.gym_tasks import TASKS
        t = TASKS[env_id]()
        return t.space, t.controls

    def goal():
        from .envs.gym_tasks import TASKS
        return TASKS[env_id]().goal
    return Task(env_id, spaces, goal)


register(Task("block", _block_spaces, None, lambda: {"cell_size": 0.05, "segment_points": 5},
              "crowdskill.service.teleop:BlockSession"))
register(Task("bottle", _bottle_spaces, _bottle_goal, _bottle_defaults,
              "crowdskill.service.teleop:BottleSession"))
for _id in ("Pendulum-v1", "InvertedPendulum-v5"):
    register(_gym(_id))
