"""``crowdskill bench library``: add and route latency, bounded growth, and the
data-oriented vs Sobol comparison."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .. import progress
from ..demonstrations import Demonstration
from ..library import KnowledgeLibrary
from ..routing import NoRoute
from ..space import StateSpace
from .streams import crowd_trajectories
from ..evaluation import Provenance, write_result


def register(sub):
    p = sub.add_parser("library", help="library add/route latency, bounded growth, Sobol baseline")
    p.add_argument("--quick", action="store_true", help="1e4 cells instead of 1e5, fewer runs")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plots", type=Path, default=None)
    p.set_defaults(func=run)


def crowd_demos(dim, n, points, t_step, seed, cdim=6):
    """1000-point demonstrations of a 12-D crowd (states from the index benchmark's crowd
    generator; controls smooth random signals)."""
    rng = np.random.default_rng(seed)
    trajs = crowd_trajectories(dim, n, points, t_step, seed=seed)
    out = []
    for k, x in enumerate(trajs):
        u = np.cumsum(rng.normal(0, 0.05, (points, cdim)), axis=0).clip(-1, 1)
        out.append(Demonstration(np.arange(points) * 0.01, x, u, mentor=f"m{k % 10}",
                                 source="scripted", outcome=("success" if k % 5 == 0 else "failure")))
    return out


def spaces(dim, cdim=6):
    return (StateSpace([f"s{i}" for i in range(dim)], np.zeros(dim), np.ones(dim)),
            StateSpace([f"u{i}" for i in range(cdim)], -np.ones(cdim), np.ones(cdim)))


def add_latency(target_cells, n_timed=30, dim=12, path=None, log=print):
    """Fill a file library to ~target_cells cells with 1000-point 12-D demonstrations,
    then time adding more (including the SQLite commit)."""
    space, controls = spaces(dim)
    step = 0.012
    t = 0.08 * (1e4 / target_cells) ** (1 / 6)
    lib = KnowledgeLibrary(space, controls, cell_size=t, segment_points=10, path=path)
    seed = 0
    with progress.bar(total=target_cells, desc="filling library", unit="cell") as bar:
        while lib.n_cells < target_cells:
            for d in crowd_demos(dim, 20, 1000, step, seed):
                r = lib.add(d)
                bar.update(r.new_cells)
            seed += 1
    log(f"  filled: {lib.n_cells} cells, {lib.stats()['segments']} segments (t = {t:.4f})")
    lat = []
    for d in crowd_demos(dim, n_timed, 1000, step, 10_000):
        t0 = time.perf_counter()
        lib.add(d)
        lat.append((time.perf_counter() - t0) * 1e3)
    return lib, np.array(lat)


def route_latency(target_cells=10_000, target_edges=100_000, n_queries=300, log=print):
    """A library of ~1e4 cells and ~1e5 edges (noisy 4-D random walks revisiting the
    same region), then locate + Dijkstra + stitching between random cell states."""
    dim = 4
    space, controls = spaces(dim, 2)
    rng = np.random.default_rng(0)
    t = 0.35 * (1e4 / target_cells) ** (1 / dim) * 0.25
    lib = KnowledgeLibrary(space, controls, cell_size=t, segment_points=3,
                           max_segments_per_edge=1, max_segments_per_cell=16)
    with progress.bar(total=target_edges, desc="building routing graph", unit="edge") as bar:
        last = 0
        for k in range(100_000):
            n = 200
            x = np.empty((n, dim))
            x[0] = rng.uniform(0.1, 0.9, dim)
            v = rng.normal(0, 0.01, dim)
            for i in range(1, n):
                v = 0.9 * v + rng.normal(0, 0.006, dim)
                x[i] = np.clip(x[i - 1] + v, 0, 1)
            lib.add(Demonstration(np.arange(n) * 0.05, x, rng.uniform(-1, 1, (n, 2))))
            if k % 20 == 0:
                e = lib.graph().n_edges
                bar.update(e - last)
                last = e
                if e >= target_edges or lib.n_cells > 3 * target_cells:
                    break
    g = lib.graph()
    log(f"  routing graph: {lib.n_cells} cells, {g.n_edges} edges (t = {t:.4f})")
    C = lib.cell_states
    lat, found = [], 0
    for _ in range(n_queries):
        a, b = C[rng.integers(len(C))], C[rng.integers(len(C))]
        t0 = time.perf_counter()
        try:
            lib.route(a, b)
            found += 1
        except NoRoute:
            pass
        lat.append((time.perf_counter() - t0) * 1e3)
    return lib, np.array(lat), found / n_queries


def growth(n1=50, factor=10, log=print):
    """Bytes of the library (cells, segments, edges; the raw log apart) after n1 and
    after factor * n1 demonstrations of the same 12-D crowd, and new cells per demo."""
    space, controls = spaces(12)
    lib = KnowledgeLibrary(space, controls, cell_size=0.15, segment_points=10,
                           max_segments_per_edge=4)
    new, curve = [], []
    total = n1 * factor
    with progress.bar(total=total, desc="growth", unit="demo") as bar:
        for chunk in range(0, total, 50):
            for d in crowd_demos(12, 50, 1000, 0.012, 500 + chunk):
                new.append(lib.add(d).new_cells)
                bar.update(1)
                s = lib.stats()
                curve.append((len(new), s["cells"], s["edges"], s["segments"], s["bytes"],
                              s["log_bytes"]))
    b1 = curve[n1 - 1][4]
    b10 = curve[-1][4]
    return b1, b10, float(np.mean(new[-10:])), curve


def run(args):
    prov = Provenance()
    from ..jobs import discretization as disc
    quick = args.quick
    report = {}
    print("== add latency ==")
    with tempfile.TemporaryDirectory() as tmp:
        lib, lat = add_latency(10_000 if quick else 100_000, path=Path(tmp) / "bench.sqlite")
        report.update(add_p50_ms=float(np.median(lat)), add_p99_ms=float(np.percentile(lat, 99)),
                      add_cells=lib.n_cells)
        lib.close()
    print(f"  add a 1000-point 12-D demonstration at {report['add_cells']} cells: "
          f"p50 {report['add_p50_ms']:.2f} ms, p99 {report['add_p99_ms']:.2f} ms")
    print("== route latency ==")
    lib, lat, found = route_latency(3_000 if quick else 10_000, 30_000 if quick else 100_000)
    g = lib.graph()
    report.update(route_p50_ms=float(np.median(lat)), route_p99_ms=float(np.percentile(lat, 99)),
                  cells=lib.n_cells, edges=g.n_edges, routes_found=found)
    print(f"  route (locate + Dijkstra + stitch) on {lib.n_cells} cells / {g.n_edges} edges: "
          f"p50 {report['route_p50_ms']:.3f} ms, p99 {report['route_p99_ms']:.3f} ms "
          f"({found:.0%} of random pairs connected)")
    print("== bounded growth ==")
    n1 = 20 if quick else 50
    b1, b10, last10, curve = growth(n1)
    report.update(bytes_1x=b1, bytes_10x=b10, new_cells_per_demo_last10=last10,
                  growth_curve=curve)
    print(f"  library bytes after {n1} demos: {b1}; after {10 * n1}: {b10} "
          f"({b10 / b1:.2f}x); raw log {curve[-1][5]} bytes; "
          f"new cells per demo over the last 10: {last10:.1f}")
    print("== data-oriented vs Sobol cells ==")
    budgets = [16, 64, 256] if quick else [16, 64, 256, 1024]
    rows = []
    cases = [("block", *disc.block_crowd(60, seed=1), disc.block_crowd(20, seed=2)[2])]
    for dim in (2, 6, 12):
        sp, ct, demos = disc.random_walk_crowd(dim, 60, seed=3)
        cases.append((f"random walk D={dim}", sp, ct, demos,
                      disc.random_walk_crowd(dim, 20, seed=4)[2]))
    for name, sp, ct, demos, held in cases:
        for r in disc.compare(sp, ct, demos, held, budgets):
            rows.append({"data": name, **r})
            print(f"  {name:<18} {r['method']:<14} cells {r['cells']:>5}  occupancy "
                  f"{r['occupancy']:.2f}  route success {r['route_success']:.2f}")
    report["sobol"] = {"rows": rows, "budgets": budgets}
    plots = args.plots or (args.json.parent if args.json else Path("out"))
    p = _plot_growth(curve, n1, Path(plots))
    print(f"wrote {p}")
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    return 0


def _plot_growth(curve, n1, folder):
    from ..plots import pyplot
    plt = pyplot()
    c = np.array(curve, float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].plot(c[:, 0], c[:, 1], label="cells")
    axes[0].plot(c[:, 0], c[:, 2], label="edges")
    axes[0].plot(c[:, 0], c[:, 3], label="segments")
    axes[1].plot(c[:, 0], c[:, 4] / 1e6, label="library (cells, segments, edges)")
    axes[1].plot(c[:, 0], c[:, 5] / 1e6, "--", label="raw demonstration log")
    axes[1].axvline(n1, color="0.6", lw=0.8)
    axes[1].axvline(10 * n1, color="0.6", lw=0.8)
    axes[0].set_ylabel("count")
    axes[1].set_ylabel("MB")
    for ax in axes:
        ax.set_xlabel("demonstrations added")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "library-growth.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
