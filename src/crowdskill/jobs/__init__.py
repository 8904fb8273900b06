"""The jobs behind ``crowdskill demo ...``: end-to-end runs that write reports and figures."""


def add_phases_argument(p):
    """``--phases`` on an OGBench command's parser: where a task in phases gets them."""
    p.add_argument("--phases", choices=("data", "hand"), default="data",
                   help="a manipulation task's phases: 'data' (found in the dataset: where "
                        "the gripper's contact changes, each phase's state chosen by what "
                        "decides its end; crowdskill.phase_finder) or 'hand' (the task's "
                        "written ones: reach, then carry, the option reported beside it); "
                        "default: data")


def add_control_argument(p, default):
    """``--control`` on an evaluation's parser (``default``: what it falls back to)."""
    from ..synthesis.controller import CONTROLS
    p.add_argument("--control", choices=CONTROLS, default=None,
                   help="crowdskill's control law: 'model' (an LQR on a local forward model "
                        "where it regulates: holding at the goal, approaching the library; "
                        "the GP along routes) or 'gp' (the paper's inverse GP everywhere); "
                        f"default: {default}")
