"""``crowdskill demo cells``: cells allocated along a crowd's trajectories, and the quick
index benchmark (the main job until the bottle puzzle lands)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..bench.streams import crowd_trajectories
from ..cells import CellAllocator
from ..plots import pyplot
from ..space import StateSpace


def cells_picture(path, n_traj=40, seed=0):
    """Cells allocated from 2-D crowd trajectories: the first trajectory allocates the
    initial cells, later ones merge or add; a plot of cells over the trajectories and
    of new cells per trajectory."""
    trajs = crowd_trajectories(2, n_traj, 200, step=0.004, seed=seed, n_skills=3, spread=2.5)
    space = StateSpace(["x", "y"], [0, 0], [1, 1])
    alloc = CellAllocator(space, cell_size=0.03, segment_points=3)
    new, order = alloc.fit(trajs, seed=seed)
    plt = pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1.3, 1]})
    for k, i in enumerate(order):
        ax.plot(trajs[i][:, 0], trajs[i][:, 1], lw=1.6 if k == 0 else 0.7,
                alpha=1.0 if k == 0 else 0.6, zorder=3 if k == 0 else 1,
                color="tab:orange" if k == 0 else "0.6")
    C = alloc.index.centres
    from matplotlib.patches import Circle
    for c in C:
        ax.add_patch(Circle(c, alloc.cell_size / 2, fill=False, lw=0.5, ec="tab:blue"))
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_title(f"{len(C)} cells (t = {alloc.cell_size}) along {n_traj} trajectories\n"
                 "orange: the first, which allocates the initial cells")
    ax2.bar(np.arange(1, len(new) + 1), new, color="tab:blue")
    ax2.set_xlabel("trajectory (in the order added)")
    ax2.set_ylabel("new cells")
    ax2.set_title("cell creation converges as data keeps coming")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return len(C), new


def run(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n, new = cells_picture(out / "cells.png")
    print(f"{n} cells along 40 crowd trajectories; new cells per trajectory: first 10 "
          f"{new[:10]}, last 10 {new[-10:]} -> {out / 'cells.png'}")
    from ..bench import index_cmd
    ns = type("Args", (), dict(dim=[12], cells=None, data=["trajectory"],
                              methods=index_cmd.ALL_METHODS, quick=True, seed=0,
                              json=out / "index-quick.json", plots=out))
    return index_cmd.run(ns)
