"""Seeds by role.

Every random draw of an evaluation (a crowd, a set of starts) is made from a seed that
has a *role*. Crowd and start seeds in ``[0, 10_000)`` are for tuning (choosing cell
sizes, controller knobs, baselines' hyperparameters); seeds in ``[10_000, 20_000)`` are
for testing, and nothing that tunes may touch them. Every start stream is also tagged
with its role (``default_rng([tag, seed])``), so tuning starts, evaluation starts and
practice starts never coincide even when their numbers do.

The seeds used before this harness existed (crowds 0, 1, 2, 777, starts from 1000 + s
and 2000) all lie in the tuning range: results on them are in-sample.
"""
from __future__ import annotations

import numpy as np

TUNING = range(0, 10_000)
TEST = range(10_000, 20_000)
DEFAULT_TEST_CROWDS = tuple(range(10_000, 10_005))
DEFAULT_TUNING_CROWDS = (100, 101)
ROLES = {"tuning": 1, "evaluation": 2, "practice": 3}


class TestSeedError(ValueError):
    """A test seed was handed to code that tunes."""
    __test__ = False  # not a pytest test class


_RAISE = object()


def role_of(seed, default=_RAISE):
    """"tuning" or "test" for a crowd or start seed; outside both ranges ``default`` if
    given (a seed of a user's own), else ValueError."""
    s = int(seed)
    if s in TUNING:
        return "tuning"
    if s in TEST:
        return "test"
    if default is not _RAISE:
        return default
    raise ValueError(f"seed {s} lies in no documented range (tuning {TUNING.start}-"
                     f"{TUNING.stop - 1}, test {TEST.start}-{TEST.stop - 1})")


def role_rng(role, seed, *more):
    """The random stream of ``role`` ("tuning", "evaluation", "practice") and ``seed``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {sorted(ROLES)}")
    return np.random.default_rng([ROLES[role], int(seed), *map(int, more)])


def starts_for(role, seed, n, sampler, *more):
    """``n`` starts drawn by ``sampler(rng) -> state`` from the stream of ``role``."""
    rng = role_rng(role, seed, *more)
    return [sampler(rng) for _ in range(int(n))]


class TuningSplit:
    """What tuning code may see: crowd seeds and a start seed, all from the tuning range.

    ``TuningSplit(crowd_seeds=(100, 101), start_seed=100, n_starts=10)``; a seed from the
    test range raises :class:`TestSeedError`. ``starts(sampler)`` gives the validation
    starts (the "tuning" stream), the same for every method tuned on this split.
    """

    def __init__(self, crowd_seeds=DEFAULT_TUNING_CROWDS, start_seed=None, n_starts=10):
        self.crowd_seeds = tuple(int(s) for s in crowd_seeds)
        self.start_seed = int(self.crowd_seeds[0] if start_seed is None else start_seed)
        self.n_starts = int(n_starts)
        if not self.crowd_seeds:
            raise ValueError("a tuning split needs at least one crowd seed")
        if self.n_starts < 1:
            raise ValueError("n_starts must be >= 1")
        for what, s in [("crowd", c) for c in self.crowd_seeds] + [("start", self.start_seed)]:
            if role_of(s) != "tuning":
                raise TestSeedError(f"{what} seed {s} is a test seed: code that tunes may "
                                    f"only use seeds {TUNING.start}-{TUNING.stop - 1}")

    def starts(self, sampler, crowd_index=0):
        """Validation starts for the ``crowd_index``-th crowd of the split."""
        return starts_for("tuning", self.start_seed, self.n_starts, sampler, crowd_index)

    def to_dict(self):
        return {"crowds": list(self.crowd_seeds), "start_seed": self.start_seed,
                "starts_per_crowd": self.n_starts}

    def __repr__(self):
        return f"TuningSplit({self.to_dict()})"
