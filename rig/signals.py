"""SIGTERM and SIGHUP end a rig command the way Ctrl-C does.

A lab PC shutting down, `systemctl stop` or a closed SSH session sends SIGTERM or SIGHUP; by default Python dies
on the spot, leaving the arm moving and the trial unmarked. Inside `terminate_like_ctrl_c()` either signal
raises `Terminated` (a KeyboardInterrupt) in the main thread instead, so every path that handles Ctrl-C (stop
the arm first, mark the trial INCOMPLETE) handles it too, and the CLI exits 128 + the signal (143, 129).
"""
from __future__ import annotations

import contextlib
import signal
import threading

HANDLED = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """The process was asked to end by `signum`."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal.Signals(self.signum).name
        super().__init__(f"{self.name} received")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@contextlib.contextmanager
def terminate_like_ctrl_c():
    """Within the block, SIGTERM/SIGHUP raise Terminated once (later ones are ignored, so the cleanup that stops
    the arm is not cut short); the previous handlers come back afterwards. Outside the main thread: a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        for s in HANDLED:
            signal.signal(s, signal.SIG_IGN)
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in HANDLED}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
