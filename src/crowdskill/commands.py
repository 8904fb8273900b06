"""Sub-commands of ``crowdskill``; each module adds its own parser here."""
from __future__ import annotations


def register_all(sub):
    bench = sub.add_parser("bench", help="run a benchmark (prints a table, writes JSON and plots)")
    bsub = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    bench.set_defaults(func=lambda a: bench.print_help())
    from .bench import index_cmd
    index_cmd.register(bsub)
