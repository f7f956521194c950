"""`rig tactile-probe [--config FILE] [--seconds 3] [--mock]`: listen to the CAN bus and print every ID seen,
its rate and DLC, both byte-order decodes, and a guess of id_scheme / controller_ids / byte_order, so a user
can pin the XELA layout on new hardware before trusting the decoder. Exit status 1 when no data frame was heard.

With --mock it listens to the simulated sensors (in the configured layout) on a virtual bus, in a minimal
simulated world built here: the first catalog object on the table, the arm at home.
"""
from __future__ import annotations

import argparse

from drivers.xela import open_bus, probe_bus
from drivers.xela_layout import XelaLayout
from rig.config import load_config
from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("tactile-probe", help="listen to the CAN bus and guess the XELA layout")
    p.add_argument("--config", default=None, help="rig config TOML (default: built-in defaults)")
    p.add_argument("--seconds", type=float, default=3.0, help="how long to listen (default 3)")
    p.add_argument("--mock", action="store_true", help="probe the simulated sensors on a virtual bus")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if not 0 < args.seconds <= 600:
        raise UserError(f"--seconds must be between 0 and 600 (got {args.seconds:g})")
    cfg = load_config(args.config)
    t = cfg["tactile"]
    if args.mock:
        report = _probe_mock(cfg, args.seconds)
    else:
        bus = open_bus(t["interface"], t["channel"], bitrate=t["bitrate"], tty_baudrate=t["tty_baudrate"])
        try:
            report = probe_bus(bus, args.seconds)
        finally:
            bus.shutdown()
    print(report.format())
    print(f"configured: {XelaLayout.from_config(t).describe()}" if _layout_ok(t) else
          "configured: the [tactile] layout in the config is invalid")
    return 0 if report.ids else 1          # nothing heard: let scripts notice


def _layout_ok(t: dict) -> bool:
    try:
        XelaLayout.from_config(t)
    except Exception:
        return False
    return True


def _probe_mock(cfg: dict, seconds: float):
    from mock.catalog import load_catalog
    from mock.sim_xela import SimXela, virtual_bus_pair
    from mock.simclock import SimClock
    from mock.world import World

    t = cfg["tactile"]
    layout = XelaLayout.from_config(t)
    catalog = load_catalog(cfg["sim"]["catalog"] or None)
    clock = SimClock(speed=cfg["sim"]["speed"])
    world = World(next(iter(catalog.values())), clock, f_max_n=cfg["gripper"]["force_limit_n"],
                  seed=cfg["sim"]["seed"])
    tx, rx = virtual_bus_pair()
    sim = SimXela(world, clock, tx, layout=layout, rate_hz=t["rate_hz"], seed=cfg["sim"]["seed"])
    world.start()
    world.place_object()
    sim.start()
    clock.start()
    try:
        return probe_bus(rx, seconds, clock, wall_limit_s=seconds / min(clock.speed, 1.0) * 2 + 2)
    finally:
        sim.stop()
        clock.stop()
        rx.shutdown()
        tx.shutdown()
