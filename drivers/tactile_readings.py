"""What every XELA tactile source does once a reading is assembled, whichever way it arrived (CAN frames decoded
by drivers/xela.py, a capture replayed through the same driver, or JSON from XELA's server in
drivers/xela_server.py): count it, hand it out in arrival order from a bounded drop-oldest queue
(drivers/drop_oldest.py; a reading it drops counts in its sensor's `overflowed`), keep the newest per sensor,
measure the rate on device time, and average a baseline.

`read()` timeouts are wall-clock: they bound how long a caller can block. A subclass runs the reader thread,
calls `_deliver_locked` under `self._lock` for each reading, and marks its life with `_mark_started`,
`_mark_stopped` and `_reader_failed` (which wake a waiting `read()`); it names itself in `_silence_message` (why
nothing came) and `_sensor_name` (for the baseline's error).
"""
from __future__ import annotations

import collections
import threading
import time

import numpy as np

from drivers.clock import HOST_CLOCK
from drivers.drop_oldest import DropOldestQueue
from drivers.errors import TactileError
from drivers.types import Clock, StreamStats, TactileSample

IDLE_WALL_S = 0.02            # the reader counts as caught up when nothing arrived for this long
GAP_PERIODS = 1.5             # a device-time gap over this many periods between readings counts as drops
FINGERS = {0: "left", 1: "right"}     # sensor index -> the finger it sits on, as `rig devices` names them


class TactileReadings:
    """The consumer side of drivers.types.TactileArray, shared by the XELA sources."""

    def __init__(self, n_sensors: int, rate_hz: float, clock: Clock | None, queue_size: int, stale_ms: float):
        self._n = int(n_sensors)
        self._rate = float(rate_hz)
        self._clock = clock or HOST_CLOCK
        self._stale_s = stale_ms / 1000.0
        self._lock = threading.Lock()
        self._stats = [StreamStats() for _ in range(self._n)]
        self._queue = DropOldestQueue(max(1, int(queue_size)), on_drop=self._count_overflow)
        self._prev: list[TactileSample | None] = [None] * self._n
        self._seq = [0] * self._n
        self._rate_win = [collections.deque(maxlen=101) for _ in range(self._n)]
        self._baseline: np.ndarray | None = None
        self._bl_acc: np.ndarray | None = None
        self._bl_cnt: list[int] = []
        self._bl_window = (0.0, 0.0)
        self._last_device_ms: float | None = None
        self._last_rx_wall = 0.0
        self._reader_error: BaseException | None = None
        self._running = False

    # ------------------------------------------------------------------------------------ for subclasses
    def _mark_started(self) -> None:
        """The reader thread is about to run: `read()` waits for readings again."""
        with self._lock:
            self._reader_error = None
            self._queue.reopen()
            self._running = True

    def _mark_stopped(self) -> None:
        """The reader thread has stopped: a waiting `read()` takes what is queued, then raises."""
        with self._lock:
            self._running = False
            self._queue.close()

    def _reader_failed(self, error: BaseException) -> None:
        """The reader thread died of `error`: a waiting `read()` takes what is queued, then raises it."""
        with self._lock:
            self._reader_error = error
            self._queue.close()

    def _count_overflow(self, dropped: TactileSample) -> None:
        self._stats[dropped.sensor].overflowed += 1

    def _silence_message(self, timeout_s: float) -> str:
        return f"no XELA reading within {timeout_s:.1f} s"

    def _reader_stopped_message(self, error: BaseException) -> str:
        return f"the XELA reader stopped: {error}; restart"

    def _sensor_name(self, sensor: int) -> str:
        return f"XELA sensor {sensor}"

    def _deliver_locked(self, sensor: int, t_host: float, t_device_ms: float, xyz: np.ndarray,
                        missing: int = 0) -> TactileSample:
        """Count and queue one complete (4, 4, 3) reading of `sensor` (call with self._lock held)."""
        prev = self._prev[sensor]
        st = self._stats[sensor]
        sample = TactileSample(t_host=t_host, t_device_ms=t_device_ms, seq=self._seq[sensor], sensor=sensor,
                               xyz=np.array(xyz, dtype=np.uint16).reshape(4, 4, 3), missing_taxels=missing)
        self._seq[sensor] += 1
        st.received += 1
        st.missing_taxels += missing
        if prev is not None:
            gap_periods = (sample.t_device_ms - prev.t_device_ms) * self._rate / 1000.0
            if gap_periods > GAP_PERIODS:
                st.dropped += int(round(gap_periods)) - 1
        self._prev[sensor] = sample
        self._rate_win[sensor].append(sample.t_device_ms)
        if self._bl_acc is not None and self._bl_window[0] <= sample.t_host <= self._bl_window[1]:
            self._bl_acc[sensor] += sample.xyz
            self._bl_cnt[sensor] += 1
        self._queue.put(sample)
        return sample

    # ------------------------------------------------------------------------------------------ consumers
    def read(self, timeout_s: float = 1.0) -> TactileSample:
        """Next complete reading of either sensor, oldest first; TactileError after `timeout_s` (wall)."""
        with self._lock:
            if not self._running and self._reader_error is None and not len(self._queue):
                raise TactileError("XELA sensors are not started: call start() before read()")
        sample = self._queue.get(timeout_s)
        with self._lock:
            if sample is None:
                if self._reader_error is not None:
                    raise TactileError(self._reader_stopped_message(self._reader_error))
                if not self._running:
                    raise TactileError("XELA sensors are not started: call start() before read()")
                raise TactileError(self._silence_message(timeout_s))
            if self._clock.now() - sample.t_host > self._stale_s:
                self._stats[sample.sensor].stale += 1
        return sample

    def latest(self) -> list[TactileSample | None]:
        with self._lock:
            return list(self._prev)

    def baseline(self) -> np.ndarray:
        if self._baseline is None:
            raise TactileError("no XELA baseline recorded yet: call record_baseline() before contact")
        return self._baseline.copy()

    def record_baseline(self, seconds: float = 0.3) -> np.ndarray:
        """Average each sensor's readings over `seconds` of the rig clock (before contact). Raw data on disk
        stays raw; consumers subtract this."""
        if not self._running:
            raise TactileError("XELA sensors are not started: call start() before record_baseline()")
        n = self._n
        t0 = self._clock.now()
        t_end = t0 + max(0.0, seconds)
        with self._lock:
            self._bl_acc = np.zeros((n, 4, 4, 3), np.float64)
            self._bl_cnt = [0] * n
            self._bl_window = (t0, t_end)
        self._clock.sleep(seconds)
        # Let the reader catch up with the readings sent up to t_end (bounded in wall time).
        wall_deadline = time.monotonic() + 1.0
        while time.monotonic() < wall_deadline:
            with self._lock:
                if all(p is not None and p.t_host >= t_end for p in self._prev):
                    break
            time.sleep(0.005)
        with self._lock:
            acc, cnt = self._bl_acc, list(self._bl_cnt)
            self._bl_acc = None
        for s, k in enumerate(cnt):
            if k == 0:
                raise TactileError(f"no reading from {self._sensor_name(s)} during the {seconds:.2f} s baseline: "
                                   f"check that sensor's cable and address")
        self._baseline = acc / np.asarray(cnt, np.float64)[:, None, None, None]
        return self._baseline.copy()

    # ------------------------------------------------------------------------------------------ reporting
    @property
    def last_device_ms(self) -> float | None:
        """Device timestamp (ms) of the newest data the reader received; None before the first."""
        return self._last_device_ms

    def reader_position_s(self) -> float | None:
        """For a simulated clock's consumer probe: how far (device time, s) the reader has read while data is
        flowing, None while it is idle (caught up, silent or stopped) so it never holds simulated time."""
        if not self._running or self._last_device_ms is None:
            return None
        if time.monotonic() - self._last_rx_wall > IDLE_WALL_S:
            return None
        return self._last_device_ms / 1000.0

    def measured_rate_hz(self, sensor: int) -> float:
        """Readings per second over the last ~100 readings of `sensor`, on device time (0.0 before two)."""
        with self._lock:
            win = list(self._rate_win[sensor])
        if len(win) < 2 or win[-1] <= win[0]:
            return 0.0
        return (len(win) - 1) * 1000.0 / (win[-1] - win[0])

    @property
    def stats(self) -> list[StreamStats]:
        with self._lock:
            return [s.copy() for s in self._stats]

    @property
    def running(self) -> bool:
        """Whether the reader thread has been started (and not stopped)."""
        return self._running

    @property
    def n_sensors(self) -> int:
        return self._n

    @property
    def nominal_rate_hz(self) -> float:
        return self._rate
