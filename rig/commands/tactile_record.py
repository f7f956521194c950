"""`rig tactile-record --seconds N --out FILE [--config FILE] [--mock]`: keep what is on the XELA CAN bus in a
standard python-can log file (candump `.log`, Vector `.asc`, `.blf`, `.csv`, `.trc`, `.db`, chosen by the
suffix), to probe later (`rig tactile-probe --replay FILE`), to replay through the driver
(`[tactile] interface = "replay"`) or to attach to a bug report. Every frame is kept, error frames included, with the bus's timestamps. The file
appears only when the capture is complete. Exit status 1 when nothing was heard.
"""
from __future__ import annotations

import argparse

from drivers.xela_capture import record_bus
from rig.commands.tactile_common import check_seconds, configured_bus, simulated_bus, wall_limit
from rig.config import load_config
from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("tactile-record", help="record the XELA CAN bus into a candump/ASC capture file")
    p.add_argument("--config", default=None, help="rig config TOML (default: built-in defaults)")
    p.add_argument("--seconds", type=float, default=5.0, help="how long to record (default 5)")
    p.add_argument("--out", required=True, metavar="FILE", help="capture file: .log (candump), .asc, .blf, .csv, "
                                                                 ".trc or .db")
    p.add_argument("--mock", action="store_true", help="record the simulated sensors on a virtual bus")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    check_seconds(args.seconds)
    cfg = load_config(args.config)
    if cfg.tactile.interface == "replay" and not args.mock:
        raise UserError("[tactile] interface = \"replay\" already plays a capture: copy the file instead")
    with (simulated_bus(cfg) if args.mock else configured_bus(cfg)) as (bus, clock):
        summary = record_bus(bus, args.out, args.seconds, clock, wall_limit_s=wall_limit(clock, args.seconds))
    print(f"recorded {summary.frames} frames ({summary.error_frames} error frames) over {summary.seconds:.2f} s "
          f"into {summary.path}")
    if not summary.frames:
        print("nothing was heard: check power, cable, bitrate (1 Mbit/s) and termination")
    return 0 if summary.frames else 1
