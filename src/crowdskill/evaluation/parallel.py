"""Episodes on Ray workers: the same episodes as :func:`.episodes.evaluate`, spread over
a machine's cores or a cluster.

``RayEpisodes(address=None, workers=None)`` starts (or joins, with ``address``) a Ray
instance on first use and keeps ``workers`` actors warm: each makes the task's
environment once, receives each policy once (a policy travels by pickle; its library
as its snapshot, :meth:`KnowledgeLibrary.__reduce__`), and then runs the episodes it is
handed, the next one whenever it finishes one (bottle episodes last 2-12 s: handed out
in turn in advance, one worker idled while the other finished). Episode ``i`` gets seed
``seed + i`` as in the serial runner and every episode starts from ``policy.reset``, so
the results are the serial run's, episode for episode, whichever worker ran it
(tested).

``crowdskill eval bottle|gym --ray [ADDRESS]`` routes every :func:`evaluate` through it
(:func:`use`).
"""
from __future__ import annotations

import itertools

from .episodes import run_episode

_counter = itertools.count()


class _Worker:
    """One warm worker: the task's environment and the policies it was given."""

    def __init__(self, task):
        self.task, self.env, self.policies = task, task.make_env(), {}

    def load(self, key, policy):
        self.policies = {key: policy}  # one policy at a time: the last one given
        return True

    def run(self, key, start, seed, keep):
        e = run_episode(self.task, self.env, self.policies[key], start, seed)
        if not keep:
            e.states = e.controls = None
        e.frames = []
        return e


class RayEpisodes:
    """``evaluate(task, policies, starts, seed, bar, keep)`` on Ray actors."""

    def __init__(self, address=None, workers=None):
        self.address = address
        self.workers = workers
        self._actors, self._task = [], None

    def _start(self, task):
        import ray
        if not ray.is_initialized():
            kw = {"address": self.address} if self.address else {"num_cpus": self.workers}
            ray.init(include_dashboard=False, log_to_driver=False, **kw)
        if self._task is not task:
            n = self.workers or max(1, int(ray.available_resources().get("CPU", 1)))
            actor = ray.remote(num_cpus=1)(_Worker)
            self._actors = [actor.remote(task) for _ in range(n)]
            self._task = task
        return ray

    def evaluate(self, task, policies, starts, seed=0, bar=None, keep=False):
        from .episodes import summarise
        ray = self._start(task)
        out, kept = {}, {}
        for name, policy in policies.items():
            key = next(_counter)
            ref = ray.put(policy)
            ray.get([a.load.remote(key, ref) for a in self._actors])
            todo, pending = list(enumerate(starts))[::-1], {}

            def hand(actor):  # the next episode to a worker that is free
                if todo:
                    i, s = todo.pop()
                    pending[actor.run.remote(key, s, seed + i, keep)] = (i, actor)

            for a in self._actors:
                hand(a)
            eps = [None] * len(starts)
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                i, actor = pending.pop(done[0])
                eps[i] = ray.get(done[0])
                hand(actor)
                if bar is not None:
                    got = [e for e in eps if e is not None]
                    bar.set_postfix(**{name: f"{sum(e.success for e in got)}/{len(got)} solved"})
                    bar.update(1)
            out[name] = summarise(eps)
            kept[name] = eps
        return (out, kept) if keep else out

    def close(self):
        import ray
        self._actors, self._task = [], None
        if ray.is_initialized():
            ray.shutdown()


_runner = None


def add_argument(parser):
    """``--ray [ADDRESS]`` on an evaluation command."""
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help="run the episodes on Ray workers: a local instance (one worker "
                             "per core), or the cluster at ADDRESS; the same results")


def from_args(args, modules=()):
    """Use Ray when ``--ray`` was given; ``modules``: the user's task modules, sent to
    the workers by value (a worker elsewhere cannot import them)."""
    if getattr(args, "ray", None) is None:
        return None
    from ray import cloudpickle
    for m in modules:
        cloudpickle.register_pickle_by_value(m)
    runner = RayEpisodes(None if args.ray == "local" else args.ray)
    use(runner)
    return runner


def use(runner):
    """Route every :func:`.episodes.evaluate` through ``runner`` (None: serial)."""
    global _runner
    _runner = runner


def current():
    return _runner
