"""`rig bench NAME`: benchmarks, one module each. Add a benchmark by appending its module to BENCH_MODULES; the
module defines `register_bench(subparsers)` that adds its sub-command (`rig bench NAME ...`) with a handler."""
from __future__ import annotations

import importlib

BENCH_MODULES = [
    "rig.bench.monitor",
    "rig.bench.acquisition",
    "rig.bench.learning",
    "rig.bench.everything",
    "rig.bench.faults",
    "rig.bench.export",
]


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (rig bench monitor, ...); each writes docs/BENCHMARKS.md")
    names = p.add_subparsers(dest="bench", metavar="NAME")
    names.required = True
    for module in BENCH_MODULES:
        importlib.import_module(module).register_bench(names)
