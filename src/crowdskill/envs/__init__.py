"""Environments (Gymnasium API): the block of the paper's Fig. 2 and the bottle puzzle."""
from .block import BlockEnv

__all__ = ["BlockEnv"]
