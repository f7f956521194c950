"""`rig demo`: the main job on the simulated rig, start to finish: calibrate one object's critical width, then
collect its labelled grasps, and say where the data went. `make demo` runs it after `rig devices --mock`."""
from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli import main as rig_main


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulated rig: calibrate and collect one object end to end")
    p.add_argument("--data", default="demo-data")
    p.add_argument("--object", default="tennis_ball")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--sim-speed", default="max")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    data = Path(args.data)
    common = ["--mock", "--sim-speed", str(args.sim_speed), "--object", args.object, "--data", str(data)]
    from protocols.registry import get_object
    known = get_object(data, args.object) if (data / "objects.toml").exists() else None
    if known is not None and known.critical_width_mm is not None:
        print(f"== '{args.object}' already calibrated in {data}: critical width {known.critical_width_mm:.3f} mm")
    else:
        print(f"== calibrating the critical width of '{args.object}' on the simulated rig")
        code = rig_main(["calibrate-critical-width", *common])
        if code:
            return code
    print(f"\n== collecting {args.trials} grasps of '{args.object}'")
    resume = ["--resume"] if (data / args.object / "session.json").exists() else []
    code = rig_main(["collect", *common, "--trials", str(args.trials), *resume])
    if code == 0:
        print(f"\ndata: {data.resolve() / args.object} (registry {data.resolve() / 'objects.toml'}); next: "
              f"`rig dataset build --data {data} --out {data}-dataset`")
    return code
