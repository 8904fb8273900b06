"""The bottle evaluation's table, report and plots."""
from __future__ import annotations

import numpy as np


def _seconds(s):
    return "-" if s is None else f"{s:.1f} s"


def print_table(rep):
    for c in rep["crowds"]:
        fams = ", ".join(f"{f['name']} {f['successes']}/{f['starts']}" for f in c["start_families"])
        base = ", ".join(f"{k} {v['successes']}" for k, v in c["baselines"].items())
        print(f"  crowd {c['seed']}: {c['demo_failures']}/{c['demos']} demonstrations failed, "
              f"{c['cells']} cells; crowdskill {fams}; self-practice {c['self_practice']}"
              + (f"; baselines {base}" if base else ""))
    if len(rep["crowds"]) > 1:
        print(f"  median {rep['median_successes']:.1f}, worst {rep['min_successes']} "
              f"(of {rep['crowds'][0]['starts']})")
    for r in rep["sweep"]:
        print(f"  sweep crowd {r['crowd']}: cell size {r['cell_size']:.4f} (x{r['factor']}): "
              f"{r['successes']}")


def render_episode(out, task, policy, start):
    """Run ``policy`` once from ``start`` on a rendering environment; writes
    ``frames.png`` (six frames side by side) and ``episode.gif``; returns the episode."""
    import imageio.v2 as imageio

    from ..envs.bottle import BottleTask
    from ..evaluation import run_episode
    t = BottleTask(task.frame, render=True)
    env = t.make_env()
    ep = run_episode(t, env, policy, start, record_every=10, render=env.render)
    env.close()
    if ep.frames:
        idx = np.linspace(0, len(ep.frames) - 1, 6).round().astype(int)
        imageio.imwrite(out / "frames.png", np.concatenate([ep.frames[i] for i in idx], axis=1))
        imageio.mimsave(out / "episode.gif", ep.frames[::2], duration=0.2)
    return ep


def _plots(out, rep):
    from ..plots import pyplot
    plt = pyplot()
    crowds = rep["crowds"]
    n = crowds[0]["starts"]
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    names = ["crowdskill"] + [f"crowdskill, {f['name']}" for f in crowds[0]["start_families"][1:]] \
        + ["after practice"] + list(crowds[0]["baselines"])
    w = 0.8 / len(names)
    for j, nm in enumerate(names):
        vals = []
        for c in crowds:
            if nm == "crowdskill":
                vals.append(c["successes"])
            elif nm == "after practice":
                vals.append(c["self_practice"][-1])
            elif nm.startswith("crowdskill, "):
                fam = nm.split(", ")[1]
                vals.append(next(f["successes"] for f in c["start_families"] if f["name"] == fam))
            else:
                vals.append(c["baselines"][nm]["successes"])
        ax.bar(np.arange(len(crowds)) + j * w, np.array(vals) / n, w, label=nm)
    ax.set_xticks(np.arange(len(crowds)) + 0.4 - w / 2)
    ax.set_xticklabels([f"crowd {c['seed']}\n({c['demo_failures']} of {c['demos']} failed)"
                        for c in crowds], fontsize=7)
    ax.set_ylabel(f"success rate ({n} starts)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=6, ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "crowds.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for c in crowds:
        ax.plot(range(len(c["self_practice"])), np.array(c["self_practice"]) / n, marker="o",
                label=f"crowd {c['seed']}")
    ax.set_xlabel("self-practice rounds")
    ax.set_ylabel("success rate (ball beneath tool)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)
    if rep["sweep"]:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for seed in sorted({r["crowd"] for r in rep["sweep"]}):
            rows = [r for r in rep["sweep"] if r["crowd"] == seed]
            ax.plot([r["factor"] for r in rows], [r["successes"] / n for r in rows], marker="o",
                    label=f"crowd {seed}")
        ax.axhline(35 / 50, color="0.5", ls=":", lw=1)
        ax.set_xlabel("cell size / chosen cell size")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "sweep.png", dpi=110)
        plt.close(fig)


def write(out, rep, task, plan):
    _plots(out, rep)
    n = rep["crowds"][0]["starts"]
    lines = ["# Bottle puzzle: autonomous solving", "",
             f"Commit {rep['provenance']['commit'][:10]}"
             f"{' (dirty)' if rep['provenance']['dirty'] else ''}; {n} starts per family.", "",
             "| crowd | failed demos | cells | " + " | ".join(
                 f"crowdskill, {f['name']}" for f in rep["crowds"][0]["start_families"])
             + " | self-practice | " + " | ".join(rep["crowds"][0]["baselines"]) + " |",
             "|---" * (4 + len(rep["crowds"][0]["start_families"])
                       + len(rep["crowds"][0]["baselines"])) + "|"]
    for c in rep["crowds"]:
        lines.append(f"| {c['seed']} | {c['demo_failures']}/{c['demos']} | {c['cells']} | "
                     + " | ".join(f"{f['successes']}/{f['starts']}" for f in c["start_families"])
                     + f" | {' -> '.join(map(str, c['self_practice']))} | "
                     + " | ".join(str(v["successes"]) for v in c["baselines"].values()) + " |")
    fam = rep["crowds"][0]["start_families"]
    lines += ["", "Starts: " + "; ".join(
        f"{f['name']}: nearest demonstration state (any outcome) {f['nearest_demo_cells_min']:.2f} "
        f"cell sizes away at least, {f['nearest_demo_cells_median']:.2f} median" for f in fam)
        + " (first crowd).", "", "![crowds](crowds.png)", "", "![success](success.png)", ""]
    if rep["sweep"]:
        lines += ["![sweep](sweep.png)", ""]
    if (out / "frames.png").exists():
        lines += ["An episode of the first crowd's controller:", "", "![frames](frames.png)", ""]
    kept = [c["library_file"] for c in rep["crowds"] if c.get("library_file")]
    if kept:
        f = kept[0]
        lines += ["## The library this left behind", "",
                  f"`{f}`: the first crowd's demonstrations and the robot's practice, one "
                  "SQLite file. Open it with", "", "```",
                  f"crowdskill library stats {f}",
                  f"crowdskill library plot {f} --dims tool_z ball_z",
                  f"crowdskill eval bottle --library {f} --starts 10",
                  f"crowdskill library rebuild {f} rebuilt.sqlite --cell-size 0.03", "```", ""]
    (out / "report.md").write_text("\n".join(lines))
