"""Reading a simulated camera past a frame-number gap that a test made.

At unlimited simulation speed the clock waits for the driver's reader thread, not for the test, so when a test
asks the device to drop frames the driver's buffer may already hold any number of frames rendered before the
drop. A fixed number of reads after the drop can then end before the gap: read until the gap has passed."""
from __future__ import annotations


def read_past_gap(camera, before=(), after: int = 3, limit: int = 600, timeout_s: float = 1.0) -> list:
    """`before` (frames already read) followed by frames read until `after` frames past the first frame-number
    gap; AssertionError when `limit` reads show no gap (more than the driver's buffer can hold)."""
    frames = list(before)
    gap_index = None
    for _ in range(limit):
        frames.append(camera.read(timeout_s))
        if gap_index is None and len(frames) > 1 and frames[-1].seq - frames[-2].seq > 1:
            gap_index = len(frames) - 1
        if gap_index is not None and len(frames) - 1 - gap_index >= after:
            return frames
    raise AssertionError(f"no frame-number gap in {limit} frames read after the drop")
