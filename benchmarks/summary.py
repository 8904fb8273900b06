"""Where every result file came from, and its headline numbers, as Markdown.

    python benchmarks/summary.py [DIR]        (default benchmarks/results)
    python benchmarks/summary.py --compare FAST_DIR [FULL_DIR]

Prints one table of provenance (commit, dirty flag, wall time, whether the file's code is
HEAD's) and one line of headline numbers per file, read from the files themselves, so
that the README's "Where it stands" can be written from them and checked against them.
Exits 1 unless every file was made from clean code that is HEAD's: a result set may be
written over several commits (one session rarely holds a whole regeneration), but each must
run the same src/, examples/, pyproject.toml and Makefile as HEAD (issue 13, item 10;
``Provenance.same_code_as``).
"""
import json
import sys
from pathlib import Path

from crowdskill.evaluation import Provenance, ledger

ROOT = Path(__file__).resolve().parents[1]


def _gym(d):
    return ", ".join(f"{m} {r['successes']}/{r['starts']}"
                     for m, r in d["methods"].items())


def bottle_table(d):
    """The README's per-crowd bottle table from ``bottle.json``."""
    sweep = {}
    for s in d.get("sweep", []):
        sweep.setdefault(s["crowd"], []).append(f"{s['successes']}")
    methods = list(d["crowds"][0].get("baselines", {}))
    factors = " / ".join(f"{f:g}" for f in sorted({s["factor"] for s in d.get("sweep", [])}))
    rows = ["| crowd (failed demos) | cells | crowdskill by start family | after practice rounds"
            f" | cell size x{factors} | " + ", ".join(methods) + " |", "|---|---|---|---|---|---|"]
    for c in d["crowds"]:
        fam = " / ".join(f"{f['successes']}" for f in c.get("start_families", []))
        practice = ", ".join(map(str, c.get("self_practice", [])[1:]))
        rows.append(f"| {c['seed']} ({c['demo_failures']} of {c['demos']}) | {c['cells']} | "
                    f"{fam or c['successes']} of {c['starts']} | {practice} | "
                    f"{' / '.join(sweep.get(c['seed'], []))} | "
                    + ", ".join(str(c["baselines"][m]["successes"]) for m in methods) + " |")
    return "\n".join(rows)


def _bottle(d):
    per = ", ".join(str(c["successes"]) for c in d["crowds"])
    out = (f"crowdskill per crowd {per} of {d['starts']} (median {d['median_successes']:g},"
           f" worst {d['min_successes']})")
    practice = [c["self_practice"][-1] for c in d["crowds"] if c.get("self_practice")]
    if practice:
        out += "; after practice " + ", ".join(map(str, practice))
    if d.get("sweep"):
        out += "; sweep " + ", ".join(f"{s['crowd']}@{s['factor']:g}x {s['successes']}"
                                      for s in d["sweep"])
    best = {m: max(c["baselines"][m]["successes"] for c in d["crowds"])
            for m in d["crowds"][0].get("baselines", {})}
    if best:
        out += "; baselines' best crowd " + ", ".join(f"{m} {n}" for m, n in best.items())
    return out


def _ogbench(d):
    if "agent" in d:  # a learned baseline's own file (`eval ogbench-agent`)
        b = d["baseline_budgets"][d["agent"]]
        return (f"mean / worst dataset: {d['agent']} {d['success_rate']:.3f} / "
                f"{d['success_rate_min']:.3f}; steps {b['steps']} ({', '.join(b['stopped'])})")
    rows = [f"crowdskill {d['success_rate']:.3f} / {d['success_rate_min']:.3f}"]
    rows += [f"{m} {b['success_rate']:.3f} / {b['success_rate_min']:.3f}"
             for m, b in d.get("baselines", {}).items()]
    return "mean / worst dataset: " + ", ".join(rows) + f"; {d['cells']} cells"


def _tuning(d):
    return "chosen: " + json.dumps(d["chosen"], sort_keys=True)[:400]


def _index(d):
    return "; ".join(f"{r['method']} {r['dim']}-D {r['cells']:,} cells {r['points_per_s']:,.0f}"
                     f" pts/s, wrong {100 * r['wrong_rate']:.3f} %, locate"
                     f" {r.get('locate_p50_us', float('nan')):.0f} us" for r in d["runs"])


def _keys(*names):
    return lambda d: ", ".join(f"{k} {d[k]:.4g}" if isinstance(d[k], float) else f"{k} {d[k]}"
                               for k in names if k in d)


HEADLINES = {  # file-name prefix -> headline
    "bottle-tuning": _tuning, "ogbench-tuning": _tuning, "bottle": _bottle,
    "gym-": _gym, "ogbench-": _ogbench, "index-": _index,
    "control": _keys("cells", "resynth_p50_ms", "resynth_p99_ms"),
    "library": _keys("route_p50_ms", "route_p99_ms", "cells", "edges", "bytes_1x",
                     "bytes_10x"),
    "rollouts": _keys("episodes", "identical", "speedup_2_over_1"),
    "scale": _keys("uploads", "acknowledged", "stored", "lost", "uploads_per_s", "speedup"),
}


def headline(name, d):
    for prefix, f in HEADLINES.items():
        if name.startswith(prefix):
            try:
                return f(d)
            except (KeyError, TypeError, ValueError) as e:
                return f"(no headline: {type(e).__name__} {e})"
    return ""


def _runs(d):
    """A result's own provenance and, in a tuning file, each dataset's record (a tuning
    writes its file dataset by dataset and keeps the datasets it was not given)."""
    return [d.get("provenance") or {}] + [r for r in (d.get("record") or {}).values()
                                          if isinstance(r, dict) and "commit" in r]


def of_heads_code(d, here):
    """Every run in result ``d`` was made at a commit with HEAD's code (``here``): the
    files it imported (its ``code``), or everything when it does not say."""
    return all(here.same_code_as(r.get("commit"), r.get("code")) for r in _runs(d))


def fresh(d, here):
    """Result ``d`` was made from clean code that is HEAD's: the rule this summary and
    regenerate.sh share."""
    return of_heads_code(d, here) and all(r.get("dirty") is False for r in _runs(d))


def summarize(folder):
    """(Markdown text, the set of commits, whether any file is dirty, lacks provenance or
    was made from code other than HEAD's)."""
    files = sorted(Path(folder).glob("*.json"))
    here = Provenance(argv=[])  # the one rule for "the same code" (Provenance.CODE_PATHS)
    commits, bad = set(), False
    lines = ["| file | commit | dirty | wall | code as HEAD's |", "|---|---|---|---|---|"]
    heads, bottle = [], None
    for f in files:
        d = json.loads(f.read_text())
        p = d.get("provenance") or {}
        commit = p.get("commit")
        commits.add(commit)
        same = of_heads_code(d, here)  # False for a file without a commit
        bad |= not fresh(d, here)
        wall = p.get("wall_s") or p.get("wall_time_s")
        lines.append(f"| {f.name} | {(commit or 'none')[:7]} | {p.get('dirty')} | "
                     f"{'' if wall is None else f'{wall:.0f} s'} | "
                     f"{'yes' if same else 'no'} |")
        heads.append(f"- **{f.stem}**: {headline(f.stem, d)}")
        if f.name == "bottle.json":
            bottle = d
    if bottle is not None:
        heads += ["", bottle_table(bottle)]
    lines += ["", *heads, "",
              f"{len(files)} files from {len(commits)} commit(s)"
              + ("; some modified, without provenance or not of HEAD's code" if bad
                 else ", all of HEAD's code")]
    return "\n".join(lines), commits, bad


def seen_table(folder):
    """How often each test seed was evaluated (the test ledger), first time first: a
    result on a seed is held-out only on the seed's first evaluation."""
    rows = ledger.entries(Path(folder) / ledger.NAME)
    if not rows:
        return "no test ledger"
    first, count = {}, ledger.seen(Path(folder) / ledger.NAME)
    for e in rows:
        first.setdefault((e["task"], int(e["seed"])), e)
    out = ["| task | test seed | evaluations | first (commit, file) |", "|---|---|---|---|"]
    for (task, seed), n in sorted(count.items()):
        f = first[(task, seed)]
        where = Path(f["result_file"]).name if f.get("result_file") else "no file"
        out.append(f"| {task} | {seed} | {n} | {(f.get('commit') or '?')[:7]}, {where} |")
    return "\n".join(out)


def _counts(name, d):
    """A result's success counts ``{key: (successes, episodes)}``, pooled over its seeds
    (crowds, datasets): what a fast rerun, made on other seeds (tuning seeds outside
    every split), is compared on. Crowds differ more than episodes do, so a pooled
    difference is flagged somewhat more often than 5 % of the time."""
    if name == "bottle":
        out = {}
        for c in d["crowds"]:
            for f in c["start_families"]:
                k, n = out.get(f"crowdskill, {f['name']}", (0, 0))
                out[f"crowdskill, {f['name']}"] = (k + f["successes"], n + f["starts"])
        return out
    if name.startswith("gym-"):
        m = d["methods"]["crowdskill"]
        return {"crowdskill": (m["successes"], m["starts"])}
    if name.startswith("ogbench-") and "tuning" not in name:
        t = [x for r in d.get("runs", []) for x in r["methods"]["crowdskill"]["tasks"]]
        return {"crowdskill": (sum(x["successes"] for x in t), sum(x["episodes"] for x in t))}
    return {}


# file prefix -> (timing, the size it was measured at): a timing of another size (the
# fast set's smaller library, its fewer rollouts) is shown, not compared
TIMINGS = {"control": ("resynth_p99_ms", "cells"), "library": ("route_p99_ms", "cells"),
           "rollouts": ("speedup_2_over_1", "episodes")}
TIMING_TOLERANCE = 0.25  # a timing has no interval: a move beyond 25 % is flagged


def compare(fast, full=ROOT / "benchmarks" / "results"):
    """Each file of the fast set (``regenerate.sh OUT --fast``) against the full file of
    the same name: pooled success rates told apart at 95 %
    (:func:`crowdskill.evaluation.tuning.apart`), timings moved by more than
    ``TIMING_TOLERANCE``. Returns ``(Markdown text, names of the headlines that moved)``."""
    from crowdskill.evaluation.tuning import apart, wilson
    rows = ["| file | headline | full | fast | moved |", "|---|---|---|---|---|"]
    moved = []
    for f in sorted(Path(fast).glob("*.json")):
        g = Path(full) / f.name
        if not g.exists():
            rows.append(f"| {f.name} | (no full file) | | | |")
            continue
        a, b = json.loads(g.read_text()), json.loads(f.read_text())
        ca, cb = _counts(f.stem, a), _counts(f.stem, b)
        for k in sorted(set(ca) & set(cb)):
            (ka, na), (kb, nb) = ca[k], cb[k]
            lo, hi = wilson(ka, na)
            m = apart(ka, na, kb, nb)
            moved += [f"{f.stem}: {k}"] if m else []
            rows.append(f"| {f.name} | {k} | {ka}/{na} [{lo:.2f}, {hi:.2f}] | {kb}/{nb} | "
                        f"{'**yes**' if m else 'no'} |")
        key, size = next((v for p, v in TIMINGS.items() if f.stem.startswith(p)), (None, None))
        if key and a.get(key) and b.get(key) is not None:
            if a.get(size) != b.get(size):
                rows.append(f"| {f.name} | {key} | {a[key]:.3g} at {size} {a.get(size)} | "
                            f"{b[key]:.3g} at {b.get(size)} | not compared (other size) |")
                continue
            r = b[key] / a[key]
            m = abs(r - 1) > TIMING_TOLERANCE
            moved += [f"{f.stem}: {key}"] if m else []
            rows.append(f"| {f.name} | {key} | {a[key]:.3g} | {b[key]:.3g} ({r:.2f}x) | "
                        f"{'**yes**' if m else 'no'} |")
    return "\n".join(rows), moved


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--compare"]:
        if len(argv) < 2:
            print("usage: summary.py --compare FAST_DIR [FULL_DIR]", file=sys.stderr)
            return 2
        text, moved = compare(*argv[1:3])
        print(text)
        print(f"\n{len(moved)} headline(s) moved beyond their interval"
              + (": " + "; ".join(moved) if moved else ""))
        return 1 if moved else 0
    folder = argv[0] if argv else ROOT / "benchmarks" / "results"
    text, commits, bad = summarize(folder)
    print(text)
    print("\nTest seeds seen (benchmarks/results/test-ledger.jsonl):\n")
    print(seen_table(folder))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
