"""`rig bench acquisition`: wall time of a simulated calibration + 20-trial collection at the fastest simulation
speed, and the recorder's CPU share at real-time speed. `rig bench learning`: epoch time with and without the
feature cache. Both print their figures and write their own section of docs/BENCHMARKS.md."""
from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

from rig.bench.monitor import DOC_PATH, cpu_model, write_section

ACQ_START, ACQ_END = "<!-- bench:acquisition -->", "<!-- /bench:acquisition -->"
LEARN_START, LEARN_END = "<!-- bench:learning -->", "<!-- /bench:learning -->"


def machine_line() -> str:
    model = cpu_model()
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


class _RecorderCPU:
    """Adds up the CPU time of the recorder's threads (protocols.recorder.Recorder) while installed."""

    def __init__(self):
        from protocols import recorder
        self._recorder = recorder
        self._orig = recorder.Recorder._guard
        self.cpu_s = 0.0
        self._lock = threading.Lock()

    def __enter__(self):
        orig, acc = self._orig, self

        def guard(rec_self, fn):
            wrapped = orig(rec_self, fn)

            def run(*a, **k):
                try:
                    return wrapped(*a, **k)
                finally:
                    with acc._lock:
                        acc.cpu_s += time.thread_time()
            return run

        self._recorder.Recorder._guard = guard
        return self

    def __exit__(self, *exc):
        self._recorder.Recorder._guard = self._orig


def bench_acquisition(object_name: str = "tennis_ball", trials: int = 20, realtime_trials: int = 2,
                      scratch: Path | None = None, out=print) -> dict:
    from rig.cli import main as rig_main
    scratch = Path(scratch or tempfile.mkdtemp(prefix="rig-bench-"))
    data = scratch / "data"
    common = ["--mock", "--object", object_name, "--data", str(data), "--quiet"]
    t0 = time.monotonic()
    if rig_main(["calibrate-critical-width", "--sim-speed", "max", *common]):
        raise RuntimeError("calibration failed")
    t_cal = time.monotonic() - t0
    t0 = time.monotonic()
    if rig_main(["collect", "--sim-speed", "max", "--trials", str(trials), *common]):
        raise RuntimeError("collection failed")
    t_collect = time.monotonic() - t0
    # Recorder CPU share at real time: a second object folder, same calibration.
    from protocols.registry import get_object, upsert_object
    rt_data = scratch / "realtime"
    info = get_object(data, object_name)
    upsert_object(rt_data, info)
    cpu0, wall0 = time.process_time(), time.monotonic()
    with _RecorderCPU() as rc:
        if rig_main(["collect", "--sim-speed", "1", "--trials", str(realtime_trials), "--mock", "--object",
                     object_name, "--data", str(rt_data), "--quiet"]):
            raise RuntimeError("real-time collection failed")
    wall = time.monotonic() - wall0
    process_cpu = time.process_time() - cpu0
    from protocols.trial_files import list_trials
    rec_wall = sum(t.meta["sync"]["duration_s"] for t in list_trials(rt_data))
    result = {"object": object_name, "trials": trials, "calibration_wall_s": round(t_cal, 1),
              "collection_wall_s": round(t_collect, 1), "per_trial_wall_s": round(t_collect / trials, 2),
              "realtime_wall_s": round(wall, 1), "recorded_s": round(rec_wall, 1),
              "recorder_cpu_s": round(rc.cpu_s, 2), "process_cpu_s": round(process_cpu, 1),
              "recorder_cpu_share_of_one_core": round(rc.cpu_s / rec_wall, 3) if rec_wall else math.nan,
              "data": str(data)}
    out(f"simulated calibration of {object_name} at max speed: {t_cal:.1f} s wall")
    out(f"simulated {trials}-trial collection at max speed: {t_collect:.1f} s wall ({t_collect / trials:.2f} s per trial)")
    out(f"recorder CPU at real time: {rc.cpu_s:.2f} s over {rec_wall:.1f} s recorded = "
        f"{100 * result['recorder_cpu_share_of_one_core']:.1f} % of one core "
        f"(whole process incl. the simulator: {process_cpu:.1f} s CPU in {wall:.1f} s)")
    return result


def bench_learning(dataset: str | Path, backbone: str = "resnet18", weights: str | None = "random", out=print) -> dict:
    from rig.learning.train import bench_epoch_times, format_bench
    result = bench_epoch_times(dataset, backbone_name=backbone, backbone_weights=weights)
    out(format_bench(result))
    return result


def _acq_handler(args) -> int:
    r = bench_acquisition(args.object, args.trials, scratch=args.scratch)
    if not args.no_doc:
        lines = ["### `rig bench acquisition`", "", f"Machine: {machine_line()}. Command: `rig bench acquisition`.",
                 "", "| what | figure |", "| --- | --- |",
                 f"| calibration of {r['object']} at max sim speed | {r['calibration_wall_s']} s wall |",
                 f"| {r['trials']}-trial collection at max sim speed | {r['collection_wall_s']} s wall "
                 f"({r['per_trial_wall_s']} s per trial) |",
                 f"| recorder CPU at real-time speed | {100 * r['recorder_cpu_share_of_one_core']:.1f} % of one core "
                 f"({r['recorder_cpu_s']} s CPU over {r['recorded_s']} s recorded) |",
                 f"| whole process at real time (simulator included) | {r['process_cpu_s']} s CPU in "
                 f"{r['realtime_wall_s']} s wall |"]
        print(f"wrote {write_section(ACQ_START, ACQ_END, lines)}")
    return 0


def _learn_handler(args) -> int:
    r = bench_learning(args.dataset, args.backbone, args.backbone_weights)
    if not args.no_doc:
        from rig.learning.train import format_bench
        lines = ["### `rig bench learning`", "",
                 f"Machine: {machine_line()}. Command: `rig bench learning --dataset DATASET "
                 f"--backbone {args.backbone}`.", "", "```", format_bench(r), "```"]
        print(f"wrote {write_section(LEARN_START, LEARN_END, lines)}")
    return 0


def _all_handler(args) -> int:
    """acquisition -> two more small simulated objects -> a dataset split by object -> learning -> exports of 24
    of those trials -> monitor."""
    from rig.bench.export import export_handler
    from rig.bench.monitor import run_bench
    from rig.cli import main as rig_main
    from rig.learning.datasets import build_dataset
    scratch = Path(tempfile.mkdtemp(prefix="rig-bench-"))
    _acq_handler(argparse.Namespace(object="tennis_ball", trials=20, scratch=scratch, no_doc=args.no_doc))
    data = scratch / "data"
    for name in ("can", "toy_cube"):
        common = ["--mock", "--sim-speed", "max", "--object", name, "--data", str(data), "--quiet"]
        if rig_main(["calibrate-critical-width", *common]) or rig_main(["collect", "--trials", "6", *common]):
            raise RuntimeError(f"collecting {name} for the learning benchmark failed")
    ds = scratch / "dataset"
    build_dataset(data, ds, test_objects=["can"], val_objects=["toy_cube"])
    _learn_handler(argparse.Namespace(dataset=ds, backbone="resnet18", backbone_weights="random", no_doc=args.no_doc))
    export_handler(argparse.Namespace(data=str(data), trials=24, object="can", no_doc=args.no_doc))
    run_bench(seconds=args.seconds, doc=None if args.no_doc else DOC_PATH)
    return 0


def register_bench(sub) -> None:
    p = sub.add_parser("acquisition", help="simulated collection wall time and recorder CPU share")
    p.add_argument("--object", default="tennis_ball")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--scratch", default=None, help="folder for the benchmark's data (default: a temp folder)")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=_acq_handler)
    p = sub.add_parser("learning", help="epoch time with and without the feature cache")
    p.add_argument("--dataset", required=True)
    p.add_argument("--backbone", default="resnet18")
    p.add_argument("--backbone-weights", default="random")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=_learn_handler)
    p = sub.add_parser("all", help="acquisition, learning and monitor benchmarks in turn")
    p.add_argument("--seconds", type=float, default=10.0, help="monitor benchmark seconds per configuration")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=_all_handler)
