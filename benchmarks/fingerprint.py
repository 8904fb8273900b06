"""Behaviour fingerprint of the library and the controllers, for refactors: the same seeds
must give the same controls, bit for bit. Hashes of every episode's controls and states
for the single controller, the partition ensemble, the open loop, Sobol cells and k-NN
on a 16-demonstration tuning crowd, then self-practice admission, deletion and rebuild.
Usage: PYTHONPATH=SRC python benchmarks/fingerprint.py OUT.json [STEPS]; compare two
checkouts' OUT.json (same machine and versions)."""
import hashlib, json, sys
import numpy as np
from crowdskill.envs.bottle import BottleTask
from crowdskill.evaluation import run_episode, starts_for
from crowdskill.jobs import bottle_methods as bm
from crowdskill.jobs.self_practice import as_demonstration
from crowdskill.mentors.bottle import beneath_start, crowd_demonstrations

def h(a):
    return hashlib.sha1(np.ascontiguousarray(a, np.float64).tobytes()).hexdigest()[:16]

out = {}
task = BottleTask(bm.FRAME); task.max_steps = int(sys.argv[2]) if len(sys.argv) > 2 else 250
env = task.make_env()
demos = crowd_demonstrations(env, 16, seed=100)
p = {**bm.PARAMS["crowdskill"]}
p["cell_size"] = bm.cell_size(task.space, demos, p)
lib = bm.build_library(task.space, task.controls, demos, p)
out["lib"] = {k: v for k, v in lib.stats().items() if k not in ("index", "bytes", "file_bytes", "log_bytes")}
starts = starts_for("tuning", 100, 2, beneath_start, 0)
single = bm.make_controller(lib, task.goal, {**p, "partitions": 1}, seed=100)
ens = bm.make_controller(lib, task.goal, p, seed=100)
bases = bm.make_baselines(task.space, task.controls, demos, lib, task.goal, single,
                          bm.PARAMS, seed=100, which=("open_loop", "sobol", "knn"))
pols = {"single": single, "ensemble": ens, **bases}
for name, pol in pols.items():
    eps = [run_episode(task, env, pol, s, i) for i, s in enumerate(starts)]
    out[name] = [{"ok": e.success, "steps": e.steps, "u": h(e.controls), "x": h(e.states),
                  "modes": dict(e.modes), "reasons": dict(e.reasons)} for e in eps]
    print(name, out[name], flush=True)
# self-practice admission, deletion, rebuild
e = run_episode(task, env, single, starts[1], 7)
d = as_demonstration(e, task, "bottle")
res = lib.add(d)
out["practice_add"] = [d.outcome, res.new_cells, res.segments, res.dropped]
lib.delete_demonstration(3)
out["after_delete"] = {k: v for k, v in lib.stats().items() if k in ("cells", "edges", "segments", "points", "demonstrations")}
rb = lib.rebuild(order_seed=5, cell_size=p["cell_size"] * 1.1)
out["rebuild"] = {k: v for k, v in rb.stats().items() if k in ("cells", "edges", "segments", "points", "demonstrations")}
ctrl = bm.make_controller(rb, task.goal, {**p, "partitions": 1}, seed=3)
e = run_episode(task, env, ctrl, starts[0], 0)
out["rebuild_ep"] = [e.success, e.steps, h(e.controls)]
json.dump(out, open(sys.argv[1], "w"), indent=1, sort_keys=True)
print("done")
