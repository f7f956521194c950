"""The one place that turns the [tactile] config into a tactile source: XELA sensors read over CAN (socketcan,
slcan, pcan, virtual), a capture replayed through the same CAN driver ("replay", `file`), or XELA's own server
("xela_server", `url`). Every one is a drivers.types.TactileArray, so nothing above knows which it got.
"""
from __future__ import annotations

from drivers.types import Clock, TactileArray
from drivers.xela import XelaSensors
from drivers.xela_server import XelaServerSensors


def open_tactile(tactile: dict, clock: Clock | None = None) -> TactileArray:
    """The configured source, not started."""
    if tactile["interface"] == "xela_server":
        return XelaServerSensors.from_config(tactile, clock=clock)
    return XelaSensors.from_config(tactile, clock=clock)
