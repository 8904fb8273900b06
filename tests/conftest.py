import os

# offscreen rendering without a display: must be chosen before mujoco is imported
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("CROWDSKILL_PROGRESS", "0")
