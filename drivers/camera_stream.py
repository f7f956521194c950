"""The receiving half of a colour camera: what happens to a frame between the device and `read()`.

The D455 driver (drivers/realsense.py, fed by its reader thread) and the simulated camera's direct backend
(mock/sim_camera.py, fed by its 30 Hz task) both use this, so a frame is counted, cut, buffered and read the
same way whichever device sent it. Per frame, in this order: `admit` counts frames lost before it and
duplicates from the device's frame numbers (drivers/frame_gaps.py; a duplicate is not delivered), `image` crops
and resizes the native image, and `deliver` queues the finished frame in a bounded drop-oldest buffer
(drivers/drop_oldest.py: a reader that falls behind loses the oldest frames, counted in `stats.overflowed`,
and the device side never waits) and keeps its device timestamp for `measured_fps`. `read` waits for the
next frame on the rig clock, so a simulated camera is waited for in simulated time, and turns a timeout or a
stalled clock into a CameraError that says what to check.
"""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from drivers.drop_oldest import ClockStalled, DropOldestQueue
from drivers.errors import CameraError
from drivers.frame_gaps import GapCounter
from drivers.types import Clock, ColorFrame, StreamStats

FPS_WINDOW = 60                 # frames over which `measured_fps` is taken


def crop_resize(image: np.ndarray, crop: tuple[int, int, int, int] | None,
                out_size: tuple[int, int]) -> np.ndarray:
    """Crop (x, y, w, h) of the native image, then resize to out_size (w, h) with INTER_AREA. Always
    returns a new contiguous array (the SDK's buffer is recycled once the frame is released)."""
    if crop is not None:
        x, y, w, h = crop
        image = image[y:y + h, x:x + w]
    if (image.shape[1], image.shape[0]) == tuple(out_size):
        return np.ascontiguousarray(image).copy()
    return cv2.resize(image, tuple(out_size), interpolation=cv2.INTER_AREA)


def frame_rate(n_frames: int, first_ms: float | None, last_ms: float | None) -> float | None:
    """Frames per second of `n_frames` frames stamped from `first_ms` to `last_ms`; None before two frames."""
    if n_frames < 2 or first_ms is None or last_ms is None or last_ms <= first_ms:
        return None
    return (n_frames - 1) * 1000.0 / (last_ms - first_ms)


def stream_mode(width: int, height: int, fps: int, out_size: tuple[int, int]) -> str:
    """The stream as `rig devices` names it: native mode, then the size `read()` hands out."""
    return f"{width}x{height} rgb8 @{fps} -> {out_size[0]}x{out_size[1]}"


class CameraStream:
    """Counting, cropping, buffering and reading one colour stream (see the module docstring for the order)."""

    def __init__(self, fps: float, clock: Clock, crop: tuple[int, int, int, int] | None,
                 out_size: tuple[int, int], buffer_frames: int):
        self.crop = tuple(crop) if crop is not None else None
        self.out_size = (int(out_size[0]), int(out_size[1]))
        self.stats = StreamStats()
        self.gaps = GapCounter(fps, self.stats)
        self._frames = DropOldestQueue(max(1, int(buffer_frames)), clock=clock, on_drop=self._count_overflow)
        self._recent_ts: deque = deque(maxlen=FPS_WINDOW + 1)
        self.last_device_ms: float | None = None     # device timestamp of the newest frame the reader handled

    def _count_overflow(self, _frame) -> None:
        self.stats.overflowed += 1

    def admit(self, counter: int | None, ts_ms: float) -> bool:
        """Count one frame (`counter` None when it carries no device counter) against the previous one; False
        for a duplicate, which is not to be delivered (it still counts as handled in `last_device_ms`)."""
        if self.gaps.update(counter, ts_ms):
            return True
        self.last_device_ms = ts_ms
        return False

    def image(self, native: np.ndarray) -> np.ndarray:
        """The output image of an admitted frame (a new array: the native buffer may be recycled)."""
        return crop_resize(native, self.crop, self.out_size)

    def deliver(self, frame: ColorFrame) -> None:
        """Queue a finished frame for `read()` (never waits; a full buffer drops its oldest frame)."""
        self.stats.received += 1
        self._recent_ts.append(frame.t_device_ms)
        self._frames.put(frame)
        self.last_device_ms = frame.t_device_ms

    def read(self, timeout_s: float, what: str) -> ColorFrame:
        """The oldest buffered frame; CameraError(`what` ...) when none arrives within `timeout_s` of rig time."""
        try:
            frame = self._frames.get(timeout_s)
        except ClockStalled as exc:
            raise CameraError(f"{what}: the rig clock stopped at {exc.at:.3f} s while waiting for a frame") from None
        if frame is None:
            raise CameraError(f"{what}: no frame within {timeout_s:.2f} s (camera unplugged, stalled or "
                              "not streaming; check the cable and `rig devices`)")
        return frame

    def clear(self) -> None:
        """Forget buffered frames (a new start: what was buffered before belongs to no one)."""
        self._frames.clear()

    def __len__(self) -> int:
        return len(self._frames)

    def measured_fps(self) -> float | None:
        """Frame rate over the last (up to) FPS_WINDOW frames, from device timestamps."""
        ts = list(self._recent_ts)
        return frame_rate(len(ts), ts[0] if ts else None, ts[-1] if ts else None)

    def gap_counts(self) -> dict:
        """How the lost frames were counted (drivers/frame_gaps.py), for describe()."""
        c = self.gaps.counts
        return {"dropped_by_number": c.by_number, "dropped_by_time": c.by_time,
                "dropped_time_fallback": c.time_fallback, "jitter_intervals": c.jitter,
                "frame_number_resets": c.resets}
