"""The live slip monitor: streaming CNN-MSTCN inference beside acquisition, the slip reflex hook, the live view.

engine: StreamingMonitor (one new frame -> p(slip), exact vs the offline model), MonitorWorker (its own thread
behind a drop-oldest queue; never blocks the recorder). reflex: SlipReflex, the protocols hook behind
`--on-slip log|stop|regrasp`. live_view / video: `rig monitor`. Imports stay light here (torch loads lazily
through engine) so `rig --help` stays fast.
"""
from __future__ import annotations

__all__ = ["StreamingMonitor", "MonitorWorker", "MonitorParts", "MonitorError", "load_run"]


def __getattr__(name):
    if name in __all__:
        from rig.monitor import engine
        return getattr(engine, name)
    raise AttributeError(name)
