"""The grasp phases a recording row can carry, as small integers for formats that want numbers (LeRobot, plots).

The recorder runs from "pre" to "hold" (protocols/grasp_lift.py); index 0 is a row without a known phase (an
imported trial has none). The order is the grasp's, so a plot of the index climbs through the grasp.
"""
from __future__ import annotations

PHASE_NAMES = ("unknown", "pre", "close", "settle", "lift", "hold")


def phase_index(name: str) -> int:
    """The phase's index in PHASE_NAMES; 0 ("unknown") for an empty or unlisted name."""
    try:
        return PHASE_NAMES.index(name)
    except ValueError:
        return 0
