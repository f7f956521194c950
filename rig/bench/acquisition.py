"""`rig bench acquisition`: wall time of a simulated calibration + 20-trial collection at the fastest simulation
speed, and the recorder's CPU share at real-time speed, printed and written to its section of
docs/BENCHMARKS.md. It runs the commands as a user does (rig.cli.main, in this process so that the recorder's
own CPU counter, Recorder.threads_cpu_s, can be read afterwards)."""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from protocols.recorder import Recorder
from protocols.registry import get_object, upsert_object
from protocols.trial_files import list_trials
from rig.bench.doc import machine_line, write_section
from rig.cli import main as rig_main

ACQ_START, ACQ_END = "<!-- bench:acquisition -->", "<!-- /bench:acquisition -->"


def bench_acquisition(object_name: str = "tennis_ball", trials: int = 20, realtime_trials: int = 2,
                      scratch: Path | None = None, out=print) -> dict:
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
    rt_data = scratch / "realtime"
    info = get_object(data, object_name)
    upsert_object(rt_data, info)
    cpu0, wall0 = time.process_time(), time.monotonic()
    recorder_cpu0 = Recorder.threads_cpu_s
    if rig_main(["collect", "--sim-speed", "1", "--trials", str(realtime_trials), "--mock", "--object",
                 object_name, "--data", str(rt_data), "--quiet"]):
        raise RuntimeError("real-time collection failed")
    recorder_cpu_s = Recorder.threads_cpu_s - recorder_cpu0
    wall = time.monotonic() - wall0
    process_cpu = time.process_time() - cpu0
    rec_wall = sum(t.meta["sync"]["duration_s"] for t in list_trials(rt_data))
    result = {"object": object_name, "trials": trials, "calibration_wall_s": round(t_cal, 1),
              "collection_wall_s": round(t_collect, 1), "per_trial_wall_s": round(t_collect / trials, 2),
              "realtime_wall_s": round(wall, 1), "recorded_s": round(rec_wall, 1),
              "recorder_cpu_s": round(recorder_cpu_s, 2), "process_cpu_s": round(process_cpu, 1),
              "recorder_cpu_share_of_one_core": round(recorder_cpu_s / rec_wall, 3) if rec_wall else math.nan,
              "data": str(data)}
    out(f"simulated calibration of {object_name} at max speed: {t_cal:.1f} s wall")
    out(f"simulated {trials}-trial collection at max speed: {t_collect:.1f} s wall ({t_collect / trials:.2f} s per trial)")
    out(f"recorder CPU at real time: {recorder_cpu_s:.2f} s over {rec_wall:.1f} s recorded = "
        f"{100 * result['recorder_cpu_share_of_one_core']:.1f} % of one core "
        f"(whole process incl. the simulator: {process_cpu:.1f} s CPU in {wall:.1f} s)")
    return result


def acquisition_handler(args) -> int:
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


def add_bench_arguments(p) -> None:
    """The options of `rig bench acquisition` (rig/commands/bench.py builds its parser when it runs)."""
    p.add_argument("--object", default="tennis_ball")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--scratch", default=None, help="folder for the benchmark's data (default: a temp folder)")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=acquisition_handler)
