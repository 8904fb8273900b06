"""One evaluation harness for every ``crowdskill eval ...``.

- :mod:`.seeds`: seeds by role. Tuning and test seeds come from disjoint ranges, every
  random stream is tagged with its role, and code that tunes takes a
  :class:`~.seeds.TuningSplit`, which refuses a test seed.
- :mod:`.episodes`: the policy protocol (``reset(start)``, ``__call__(state, t)``) and
  the one episode runner, which also counts each step's decision mode.
- :mod:`.tuning`: grid search over validation episodes, the same budget for every method;
  ties go to the coarser library (:func:`.tuning.coarser`).
- :mod:`.provenance`: what every result file says about where it came from.
"""
from .episodes import Episode, EpisodeSummary, evaluate, run_episode, summarise
from .provenance import Provenance, write_result
from .seeds import ROLES, TestSeedError, TuningSplit, role_of, role_rng, starts_for
from .tuning import coarser, grid_search

__all__ = ["Episode", "EpisodeSummary", "evaluate", "run_episode", "summarise", "Provenance",
           "write_result", "ROLES", "TestSeedError", "TuningSplit", "role_of", "role_rng",
           "starts_for", "coarser", "grid_search"]
