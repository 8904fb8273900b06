"""The ``crowdskill bench index`` command: table, JSON and plots."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import progress
from . import index_bench as ib
from ..evaluation import Provenance, write_result

ALL_METHODS = ["dualgraph", "dualgraph-nohint", "hnswlib", "usearch", "faiss", "ckdtree",
               "brute"]
CAPTION = ("points/s: each competitor driven point by point from Python, as a user would"
           " drive it (the decision loop is Python); dualgraph takes a trajectory per call."
           " query_us / insert_us: p50 of one call of each library's own k = 1 query /"
           " single-point add, timed alone. Memory: peak RSS growth over the stream."
           " false_new / false_merge: among the decisions checked (every one up to 1e6"
           " points, else a uniform sample).")
BRUTE_MAX_CELLS = 50_000


def register(sub):
    p = sub.add_parser("index", help="dual-graph index against hnswlib, faiss, cKDTree, brute force",
                       description=ib.__doc__)
    p.add_argument("--dim", type=int, nargs="+", default=[12], help="state dimensions D")
    p.add_argument("--cells", type=int, nargs="+", default=None,
                   help="target cell counts (default 1e5; --quick: 1e4)")
    p.add_argument("--data", nargs="+", default=["trajectory", "uniform"],
                   choices=["trajectory", "uniform"])
    p.add_argument("--methods", nargs="+", default=ALL_METHODS, choices=ALL_METHODS)
    p.add_argument("--quick", action="store_true", help="1e4 cells, a minute or so")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell-size", type=float, default=None,
                   help="the cell size t (default: calibrated so that the stream ends near "
                        "--cells cells; one configuration only)")
    p.add_argument("--check-sample", type=int, default=ib.CHECK_SAMPLE,
                   help=f"decisions checked exactly on streams longer than "
                        f"{ib.CHECK_ALL_UP_TO:,} (a uniform sample; default "
                        f"{ib.CHECK_SAMPLE:,})")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--plots", type=Path, default=None,
                   help="folder for PNG plots (default: next to --json, else ./out)")
    p.set_defaults(func=run)


def run(args):
    if args.cell_size is not None and len(args.dim) * len(args.data) * len(args.cells or [0]) > 1:
        raise SystemExit("--cell-size fixes one configuration's t: give one --dim, --data "
                         "and --cells")
    prov = Provenance()
    cells_list = args.cells or ([10_000] if args.quick else [100_000])
    runs = []
    for kind in args.data:
        for dim in args.dim:
            for cells in cells_list:
                runs.extend(_run_config(kind, dim, cells, args))
                if args.json:  # keep what is done if a later configuration fails
                    write_result(args.json, {"runs": runs, "partial": True}, prov)
    report = {"caption": CAPTION, "runs": runs}
    fits = scaling_fits(runs)
    if fits:
        report["scaling"] = fits
    print_table(runs)
    for f in fits:
        print(f"dist evals per insert ({f['method']}, {f['data']}, D={f['dim']}): "
              f"{f['a']:.1f} + {f['c']:.2f} ln n  (power-law exponent {f['exponent']:.3f}, "
              f"n = {f['n_min']:.0f}..{f['n_max']:.0f})")
    if args.json:
        write_result(args.json, report, prov)
        print(f"wrote {args.json}")
    plots = args.plots or (args.json.parent if args.json else Path("out"))
    stem = args.json.stem if args.json else "index"
    for path in plot(runs, plots, stem):
        print(f"wrote {path}")
    return 0


def _run_config(kind, dim, cells, args):
    print(f"\n== {kind} stream, D={dim}, ~{cells} cells ==")
    trajs, t, held, held_trajs = ib.make_stream(kind, dim, cells, seed=args.seed,
                                                cell_size=args.cell_size)
    n_pts = sum(len(x) for x in trajs)
    print(f"  t = {t:.5g}, {n_pts} points, {len(held)} held-out states")
    out = []
    for name in args.methods:
        if name == "brute" and cells > BRUTE_MAX_CELLS:
            print(f"  brute: skipped above {BRUTE_MAX_CELLS} cells")
            continue
        if name == "dualgraph-nohint" and kind == "uniform":
            continue  # uniform points have no trajectory, so no hint to leave out
        with progress.bar(total=n_pts, desc=f"  {name}", unit="pt") as bar:
            res = ib.run_one(name, trajs, held, held_trajs, t, dim, kind, int(cells * 1.2),
                             progress=bar.update, check_sample=args.check_sample)
        out.append(res)
    return out


def print_table(runs):
    cols = [("method", "{}"), ("data", "{}"), ("dim", "{}"), ("cells", "{}"),
            ("points_per_s", "{:.0f}"), ("false_new", "{}"), ("false_merge", "{}"),
            ("decisions_checked", "{}"), ("wrong_rate", "{:.3%}"),
            ("locate_recall", "{:.4f}"), ("locate_p50_us", "{:.1f}"),
            ("locate_p99_us", "{:.1f}"), ("locate_hint_recall", "{:.4f}"),
            ("locate_hint_p50_us", "{:.1f}"), ("query_us", "{:.1f}"), ("insert_us", "{:.1f}"),
            ("dist_evals_per_op", "{:.1f}"),
            ("peak_mem_mb", "{:.1f}")]
    rows = [[("-" if r.get(c) is None else f.format(r[c])) for c, f in cols] for r in runs]
    head = [c for c, _ in cols]
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    print()
    print(CAPTION)
    print("  ".join(h.rjust(w[i]) for i, h in enumerate(head)))
    for r in rows:
        print("  ".join(v.rjust(w[i]) for i, v in enumerate(r)))
    for kind, dim, cells in sorted({(r["data"], r["dim"], r["cells"] // 1000) for r in runs}):
        base = [r for r in runs if r["data"] == kind and r["dim"] == dim
                and r["cells"] // 1000 == cells]
        ours = next((r for r in base if r["method"] == "dualgraph"), None)
        hn = next((r for r in base if r["method"] == "hnswlib"), None)
        if ours and hn:
            print(f"  {kind} D={dim}: dualgraph streams {ours['points_per_s'] / hn['points_per_s']:.1f}x "
                  f"hnswlib's points/s")


def scaling_fits(runs):
    """Fit distance evaluations per insert against cells, from the runs' growth curves."""
    fits = []
    for r in runs:
        ev = r.get("insert_evals_curve")
        if not ev or len(ev) < 4:
            continue
        n = np.array([e[0] for e in ev], float)
        y = np.array([e[1] for e in ev], float)
        ok = (n >= 1000) & (y > 0)
        if ok.sum() < 3:
            continue
        n, y = n[ok], y[ok]
        c, a = np.polyfit(np.log(n), y, 1)
        expo = np.polyfit(np.log(n), np.log(y), 1)[0]
        fits.append({"method": r["method"], "data": r["data"], "dim": r["dim"], "a": float(a),
                     "c": float(c), "exponent": float(expo), "n_min": float(n.min()),
                     "n_max": float(n.max())})
    return fits


def plot(runs, folder, stem="index"):
    """``STEM-throughput.png`` and ``STEM-dist-evals.png`` in ``folder``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    groups = sorted({(r["data"], r["dim"]) for r in runs})
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 4), squeeze=False)
    for ax, (kind, dim) in zip(axes[0], groups):
        for r in runs:
            if (r["data"], r["dim"]) != (kind, dim) or len(r["curve"]) < 2:
                continue
            c = np.array(r["curve"], float)
            # throughput over each stretch of the stream, against cells at its end
            cells = c[1:, 0]
            dt = np.diff(c[:, 1])
            pts = np.diff(np.array(r["points_curve"], float)) if "points_curve" in r else None
            if pts is None:
                continue
            ok = (dt > 0) & (cells > 0)
            ax.loglog(cells[ok], pts[ok] / dt[ok], label=r["method"])
        ax.set_xlabel("cells")
        ax.set_ylabel("points / s")
        ax.set_title(f"{kind}, D={dim}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    p = folder / f"{stem}-throughput.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, ax = plt.subplots(figsize=(6, 4))
    for r in runs:
        ev = r.get("insert_evals_curve")
        if ev:
            e = np.array(ev, float)
            ax.loglog(e[:, 0], e[:, 1], marker=".", label=f"{r['method']} {r['data']} D={r['dim']}")
    ax.set_xlabel("cells")
    ax.set_ylabel("distance evaluations per insert")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = folder / f"{stem}-dist-evals.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
