"""Cell indexes: the dual-graph index of the paper and an exact reference."""
from .base import CellIndex
from .dualgraph import DualGraphIndex
from .exact import ExactIndex

__all__ = ["CellIndex", "DualGraphIndex", "ExactIndex"]
