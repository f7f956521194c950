"""The rig clock. On hardware it is the host's monotonic clock; the simulated rig passes its own clock with
the same two methods, so every driver, recorder and timeout runs on simulated time there."""
from __future__ import annotations

import time


class MonotonicClock:
    """time.monotonic with the Clock interface (drivers.types.Clock)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


HOST_CLOCK = MonotonicClock()
