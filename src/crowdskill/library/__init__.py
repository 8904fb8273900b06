"""The knowledge library and its parts, one job each:

- :mod:`.knowledge`: :class:`KnowledgeLibrary`, the facade users call (add, locate,
  route, the raw log, rebuild).
- :mod:`.store`: the schema, transactions, the raw log and the cell index's snapshot,
  in an SQLite file (default) or a PostgreSQL schema (:mod:`.store_postgres`).
- :mod:`.log`: every change as an entry (add, tombstone) in an order a builder can
  trust; :mod:`.builder`: ingest processes that append to it and the one builder that
  applies it; :mod:`.snapshot`: the published library that readers load.
- :mod:`.archive`: the segments and the edges they form, bounded by competition.
- :mod:`.policy`: which demonstrations are routed, which segments a full edge keeps.
- :mod:`.router`: goal regions to cells, Dijkstra, the stitched :class:`Route`.
"""
from .archive import Segment
from .knowledge import AddResult, KnowledgeLibrary
from .policy import CrowdPolicy
from .router import Route, Router

__all__ = ["KnowledgeLibrary", "AddResult", "Segment", "Route", "Router", "CrowdPolicy"]
