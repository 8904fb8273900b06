"""Sub-commands of ``crowdskill``; each job or benchmark module adds its parser here."""
from __future__ import annotations

from pathlib import Path

DATA = Path("crowdskill-data")


def _group(sub, name, help_):
    p = sub.add_parser(name, help=help_)
    s = p.add_subparsers(dest=f"{name}_command", metavar="COMMAND")
    p.set_defaults(func=lambda a: p.print_help())
    return p, s


def register_all(sub):
    from .bench import (control_cmd, formats_cmd, index_cmd, library_cmd, rollouts_cmd,
                        scale_cmd, service_cmd)
    from .jobs import library_cmds

    demo, dsub = _group(sub, "demo", "run an end-to-end job (default: the main job, "
                                     "`demo bottle`)")
    demo.add_argument("--out", default=str(DATA / "demo"), help="output folder")
    demo.set_defaults(func=_main_job)
    c = dsub.add_parser("cells", help="cells allocated along trajectories + the quick index benchmark")
    c.add_argument("--out", default=str(DATA / "cells"))
    c.set_defaults(func=_lazy("crowdskill.jobs.cells_demo"))
    b = dsub.add_parser("block", help="the paper's Fig. 2 and data-oriented vs grid/Sobol cells")
    b.add_argument("--out", default=str(DATA / "block"))
    b.add_argument("--quick", action="store_true", help="fewer budgets and dimensions")
    b.set_defaults(func=_lazy("crowdskill.jobs.block_demo"))

    _, bsub = _group(sub, "bench", "run a benchmark (prints a table, writes JSON and plots)")
    index_cmd.register(bsub)
    library_cmd.register(bsub)
    control_cmd.register(bsub)
    service_cmd.register(bsub)
    rollouts_cmd.register(bsub)
    scale_cmd.register(bsub)
    formats_cmd.register(bsub)

    _, lsub = _group(sub, "library", "inspect and rebuild knowledge libraries")
    library_cmds.register(lsub)

    from .service import cli as service_cli
    service_cli.register(sub)

    from .jobs import bottle_eval, gym_eval
    _, esub = _group(sub, "eval", "evaluate synthesized skills against baselines")
    gym_eval.register(esub)
    bottle_eval.register_eval(esub)
    from .jobs import ogbench_agents, ogbench_data, ogbench_eval
    ogbench_eval.register(esub)
    ogbench_agents.register(esub)
    _, datasub = _group(sub, "data", "generate a benchmark's dataset from its published recipe")
    _, impsub = _group(sub, "import", "read a benchmark's dataset file into a knowledge library")
    ogbench_data.register(datasub, impsub)
    from .jobs import dataset_cmds
    _, expsub = _group(sub, "export", "write a library's demonstrations in a dataset format "
                                      "(lerobot, minari, robomimic, ogbench)")
    dataset_cmds.register(impsub, expsub)
    from .jobs import bottle_tune
    _, tsub = _group(sub, "tune", "choose a task's parameters on its tuning split "
                                  "(the same budget of validation episodes for every method)")
    bottle_tune.register(tsub)
    from .jobs import ogbench_tune
    ogbench_tune.register(tsub)
    bt = dsub.add_parser("bottle", help="the bottle puzzle end to end: crowd -> library -> "
                                        "autonomous solves -> report (the main job)")
    bottle_eval.add_arguments(bt)
    bt.set_defaults(func=bottle_eval.run)


def _lazy(module):
    def run(args):
        import importlib
        return importlib.import_module(module).run(args)
    return run


def _main_job(args):
    """The main job: the bottle puzzle end to end on its small default."""
    from .jobs import bottle_eval
    import argparse
    ns = argparse.Namespace(starts=None, full=False, rounds=None, json=None, seed=0,
                            no_baselines=False, crowds=None, crowd_seeds=None,
                            start_seed=None, cell_size_sweep=False, resume=False, quick=False, jobs=1,
                            params=None,
                            out=str(DATA / "bottle") if args.out == str(DATA / "demo") else args.out)
    return bottle_eval.run(ns)
