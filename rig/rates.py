"""Measure the live rates of a rig's streams on the rig clock (simulated time on the simulated rig)."""
from __future__ import annotations

import threading
from dataclasses import dataclass

from drivers.errors import DeviceError
from drivers.types import RigDevices


@dataclass
class StreamRate:
    name: str
    samples: int
    rate_hz: float
    nominal_hz: float
    dropped: int = 0

    @property
    def error_pct(self) -> float:
        return 100.0 * (self.rate_hz - self.nominal_hz) / self.nominal_hz if self.nominal_hz else float("nan")


def _rate(times_ms: list[float]) -> float:
    if len(times_ms) < 2 or times_ms[-1] <= times_ms[0]:
        return 0.0
    return (len(times_ms) - 1) / ((times_ms[-1] - times_ms[0]) / 1000.0)


def measure_rates(devices: RigDevices, seconds: float = 3.0) -> list[StreamRate]:
    """Read the camera and both tactile sensors for `seconds` of rig time; rates from device timestamps."""
    clock = devices.clock
    cam_t: list[float] = []
    tac_t: dict[int, list[float]] = {i: [] for i in range(devices.tactile.n_sensors)}
    cam_drop0 = devices.camera.stats.dropped
    stop = threading.Event()
    failure: list[BaseException] = []

    def tactile_loop():
        try:
            while not stop.is_set():
                s = devices.tactile.read(timeout_s=3.0)
                tac_t[s.sensor].append(s.t_device_ms)
        except DeviceError as exc:
            failure.append(exc)

    th = threading.Thread(target=tactile_loop, name="rate-tactile", daemon=True)
    th.start()
    try:
        end = clock.now() + seconds
        while clock.now() < end:
            cam_t.append(devices.camera.read(timeout_s=3.0).t_device_ms)
    finally:
        stop.set()
        th.join(timeout=3.0)
    if failure:
        raise failure[0]
    out = [StreamRate("camera", len(cam_t), _rate(cam_t), devices.camera.nominal_fps,
                      devices.camera.stats.dropped - cam_drop0)]
    for i, times in tac_t.items():
        out.append(StreamRate(f"tactile[{i}]", len(times), _rate(times), devices.tactile.nominal_rate_hz))
    return out
