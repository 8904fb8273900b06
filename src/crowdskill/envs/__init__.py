"""Environments (Gymnasium API): the block of the paper's Fig. 2 and the bottle puzzle."""
import gymnasium as gym

from .block import BlockEnv

if "BottlePuzzle-v0" not in gym.registry:
    gym.register("BottlePuzzle-v0", entry_point="crowdskill.envs.bottle:BottlePuzzleEnv")

__all__ = ["BlockEnv"]
