"""Pictures of a library: cells and routing edges projected onto two state dimensions,
with demonstrations and a synthesized route drawn over them (the paper's Fig. 2)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot on the Agg backend (files, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_library(lib, path, dims=(0, 1), demos=(), route=None, title=None, ax=None,
                 max_edges=20000, cell_boxes=None):
    """Write a PNG of ``lib`` projected onto state dimensions ``dims`` (names or
    indices). Cells are drawn as squares of the cell size (or dots when there are many),
    edges as arrows between cell centres, ``demos`` as thin lines, ``route`` thick."""
    plt = pyplot()
    names = lib.space.names
    i, j = [names.index(d) if isinstance(d, str) else int(d) for d in dims]
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
    C = lib.cell_states
    span = lib.space.span
    if cell_boxes is None:
        cell_boxes = len(C) <= 400
    if cell_boxes:
        from matplotlib.patches import Rectangle
        w, h = lib.cell_size * span[i], lib.cell_size * span[j]
        for c in C:
            ax.add_patch(Rectangle((c[i] - w / 2, c[j] - h / 2), w, h, fill=False, lw=0.6,
                                   ec="0.55"))
    ax.scatter(C[:, i], C[:, j], s=6 if len(C) < 2000 else 1, c="0.35", zorder=2,
               label=f"{len(C)} cells")
    g = lib.graph()
    if g.n_edges:
        k = np.arange(g.n_edges)
        if g.n_edges > max_edges:
            k = np.random.default_rng(0).choice(g.n_edges, max_edges, replace=False)
        a, b = C[g.src[k]], C[g.dst[k]]
        from matplotlib.collections import LineCollection
        ax.add_collection(LineCollection(np.stack([a[:, [i, j]], b[:, [i, j]]], axis=1),
                                         colors="tab:blue", linewidths=0.4, alpha=0.5,
                                         zorder=1, label=f"{g.n_edges} edges"))
    for n, d in enumerate(demos):
        ax.plot(d.states[:, i], d.states[:, j], lw=1.0, alpha=0.8,
                label=f"demo {n + 1} ({d.mentor}, {d.outcome})" if len(demos) <= 6 else None)
    if route is not None:
        ax.plot(route.states[:, i], route.states[:, j], color="tab:red", lw=2.5, zorder=4,
                label=f"route ({len(route.segments)} segments)")
        ax.plot(*route.states[0, [i, j]], "o", color="tab:red", zorder=5)
        ax.plot(*route.states[-1, [i, j]], "*", ms=12, color="tab:red", zorder=5)
    u = lib.space.units
    ax.set_xlabel(f"{names[i]}" + (f" [{u[i]}]" if u[i] else ""))
    ax.set_ylabel(f"{names[j]}" + (f" [{u[j]}]" if u[j] else ""))
    ax.set_title(title or "cells, routing edges and demonstrations")
    ax.legend(fontsize=7, loc="best")
    ax.autoscale()
    if own:
        fig.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return path
