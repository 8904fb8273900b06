"""crowdskill: robots learning physical skills from a crowd of mentors.

Data flow: demonstrations -> cells (:mod:`crowdskill.cells`, :mod:`crowdskill.index`)
-> routes -> controls.
"""
__version__ = "0.1.0"

import os as _os

# MuJoCo picks its OpenGL platform when it is imported; without a display the default
# (GLFW) cannot render, so headless machines render offscreen with EGL unless told
# otherwise (MUJOCO_GL=osmesa with Debian's libosmesa6 also works).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
