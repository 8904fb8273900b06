"""``crowdskill demo block``: the paper's Fig. 2 and the data-oriented vs pre-allocated
comparison, with figures."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import progress
from ..envs.block import BlockEnv
from ..goals import Region
from ..library import KnowledgeLibrary
from ..mentors.block import pd_mentor, record
from ..plots import pyplot, plot_library
from . import discretization as disc


def fig2(out: Path):
    """A 4 x 4 full-factorial grid over (x, v), three demonstrations, the routing graph
    and a route between two states that no demonstration connects."""
    env = BlockEnv(friction_spread=0.0)
    space, controls = env.state_space(), env.control_space()
    # each mentor takes over where the previous one left the block
    demos = [record(env, pd_mentor(0.45), [0.1, 0.0], 60, mentor="mentor 1")]
    for target, who in ((0.9, "mentor 2"), (0.2, "mentor 3")):
        demos.append(record(env, pd_mentor(target), demos[-1].states[-1], 60, mentor=who))
    goal = Region(space, {"x": (0.8, 1.0), "v": (-0.15, 0.15)}, name="x > 0.8 m at rest")
    start = [0.1, 0.0]
    paths = {}
    for name, kw in (("grid", dict(preallocated=disc.grid_cells(space, 4), cell_size=0.25)),
                     ("data", dict(cell_size=0.12))):
        lib = KnowledgeLibrary(space, controls, segment_points=5, **kw)
        for d in demos:
            lib.add(d)
        route = lib.route(start, goal)
        used = sorted({lib.segment(s).mentor for s in route.segments})
        title = (f"{'4x4 grid' if name == 'grid' else 'data-oriented'} cells: route "
                 f"0.1 m -> {goal.name}\nstitches {', '.join(used)}")
        p = out / f"fig2-{name}.png"
        plot_library(lib, p, demos=demos, route=route, title=title,
                     cell_boxes=True)
        paths[name] = (p, lib.n_cells, lib.graph().n_edges, used)
    return paths


def comparison(out: Path, quick=False):
    budgets = [16, 64, 256] if quick else [16, 64, 256, 1024]
    cases = [("block", *disc.block_crowd(40 if quick else 60, seed=1),
              disc.block_crowd(20, seed=2)[2])]
    for dim in ((2, 6) if quick else (2, 6, 12)):
        sp, ct, demos = disc.random_walk_crowd(dim, 40 if quick else 60, seed=3)
        held = disc.random_walk_crowd(dim, 20, seed=4)[2]
        cases.append((f"random walk D={dim}", sp, ct, demos, held))
    rows = []
    with progress.bar(total=len(cases) * len(budgets), desc="discretizations") as bar:
        for name, sp, ct, demos, held in cases:
            for r in disc.compare(sp, ct, demos, held, budgets, progress=bar.update):
                rows.append({"data": name, **r})
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name in dict.fromkeys(r["data"] for r in rows):
        for method, ls in (("data-oriented", "-"), ("sobol", "--")):
            rr = [r for r in rows if r["data"] == name and r["method"] == method]
            x = [r["cells"] for r in rr]
            axes[0].semilogx(x, [r["route_success"] for r in rr], ls, marker="o",
                             label=f"{name}, {method}")
            axes[1].semilogx(x, [r["occupancy"] for r in rr], ls, marker="o",
                             label=f"{name}, {method}")
    axes[0].set_ylabel("route success (held-out start/goal pairs)")
    axes[1].set_ylabel("fraction of cells holding data")
    for ax in axes:
        ax.set_xlabel("cells")
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    p = out / "discretization.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return rows, p


def run(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    f = fig2(out)
    for name, (p, cells, edges, used) in f.items():
        print(f"Fig. 2 ({name}): {cells} cells, {edges} edges; the route stitches "
              f"{', '.join(used)} -> {p}")
    rows, p = comparison(out, quick=args.quick)
    print("\n  data                method          budget  cells  occupancy  route_success")
    for r in rows:
        print(f"  {r['data']:<18}  {r['method']:<14}  {r['budget']:>6}  {r['cells']:>5}  "
              f"{r['occupancy']:>9.2f}  {r['route_success']:>13.2f}")
    (out / "discretization.json").write_text(json.dumps(rows, indent=1))
    print(f"wrote {p} and {out / 'discretization.json'}")
    return 0
