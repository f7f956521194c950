"""`rig bench all`: every benchmark in turn on data it collects itself (acquisition, two more small simulated
objects split into a dataset for learning, exports of 24 of those trials, the live monitor)."""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from rig.bench.acquisition import acquisition_handler
from rig.bench.doc import DOC_PATH
from rig.bench.export import export_handler
from rig.bench.learning import learning_handler
from rig.bench.monitor import run_bench
from rig.cli import main as rig_main
from rig.learning.datasets import build_dataset


def all_handler(args) -> int:
    """acquisition -> two more small simulated objects -> a dataset split by object -> learning -> exports of 24
    of those trials -> monitor."""
    scratch = Path(tempfile.mkdtemp(prefix="rig-bench-"))
    acquisition_handler(argparse.Namespace(object="tennis_ball", trials=20, scratch=scratch, no_doc=args.no_doc))
    data = scratch / "data"
    for name in ("can", "toy_cube"):
        common = ["--mock", "--sim-speed", "max", "--object", name, "--data", str(data), "--quiet"]
        if rig_main(["calibrate-critical-width", *common]) or rig_main(["collect", "--trials", "6", *common]):
            raise RuntimeError(f"collecting {name} for the learning benchmark failed")
    ds = scratch / "dataset"
    build_dataset(data, ds, test_objects=["can"], val_objects=["toy_cube"])
    learning_handler(argparse.Namespace(dataset=ds, backbone="resnet18", backbone_weights="random", no_doc=args.no_doc))
    export_handler(argparse.Namespace(data=str(data), trials=24, object="can", no_doc=args.no_doc))
    run_bench(seconds=args.seconds, doc=None if args.no_doc else DOC_PATH)
    return 0


def add_bench_arguments(p) -> None:
    """The options of `rig bench all` (rig/commands/bench.py builds its parser when it runs)."""
    p.add_argument("--seconds", type=float, default=10.0, help="monitor benchmark seconds per configuration")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=all_handler)
