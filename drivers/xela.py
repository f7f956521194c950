"""The XELA uSkin driver: both finger sensors on one CAN bus, through python-can.

One reader thread owns the bus. It decodes taxel frames with a configurable layout (drivers/xela_layout.py)
and assembles complete 4x4x3 readings per sensor, which `read()` hands out in arrival order from a bounded
queue. The decoder's order matters (REFERENCE.md section 3): SocketCAN error frames carry standard IDs such as
0x004 that are also uSPa44 taxel IDs, so `is_error_frame` is checked before anything else; then remote,
extended and too-short frames; then IDs that are not ours. Every dropped frame is counted.

A reading is complete when all 16 taxels arrived since the previous one. It is closed early, with the missing
taxels filled from the previous reading and counted in `missing_taxels`, when a taxel repeats or when the bus
goes quiet for more than half a period (`sync_gap_ms`; it keeps a reading that lost its first or last frame
from being glued onto the next one). The partial reading seen while the reader joins a running stream is
discarded, not counted.

Times: `t_host` is the injected rig clock when the reading's last frame was decoded; `t_device_ms` is that
frame's bus timestamp (kernel time on socketcan, host time on slcan, the sender's time on a virtual bus with
preserve_timestamps). Rates are measured on bus timestamps, so a simulated bus reports simulated-time rates.
`read()` timeouts are wall-clock: they bound how long a caller can block.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field
import can
import numpy as np

from drivers.clock import HOST_CLOCK
from drivers.errors import TactileError
from drivers.types import Clock, DeviceInfo, StreamStats, TactileSample
from drivers.xela_layout import MIN_DLC, N_TAXELS, XelaLayout, scheme_id

INTERFACES = ("socketcan", "slcan", "pcan", "virtual")
_JOIN_S = 2.0
_IDLE_WALL_S = 0.02          # reader counts as caught up when no frame arrived for this long


def open_bus(interface: str, channel: str, bitrate: int = 1_000_000, tty_baudrate: int = 3_000_000,
             **options) -> can.BusABC:
    """Open a CAN bus with interface and channel always explicit (so ~/can.conf and CAN_* variables cannot pick
    another adapter). socketcan ignores the bitrate (set it with `ip link`); slcan needs the serial baud; pcan
    recovers from bus-off by itself."""
    if interface not in INTERFACES:
        raise TactileError(f"[tactile] interface {interface!r} is not one of {', '.join(INTERFACES)}")
    kwargs: dict = dict(options)
    if interface == "slcan":
        kwargs.setdefault("tty_baudrate", tty_baudrate)
        kwargs.setdefault("bitrate", bitrate)
    elif interface == "pcan":
        kwargs.setdefault("bitrate", bitrate)
        kwargs.setdefault("auto_reset", True)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        hint = {"socketcan": f"check `ip link show {channel}` (bring it up with `sudo ip link set {channel} up "
                             f"type can bitrate {bitrate}`)",
                "slcan": f"check that the adapter is plugged in at {channel} and [tactile] tty_baudrate",
                "pcan": "check that the PCAN driver is installed and the adapter plugged in",
                "virtual": "virtual buses need no hardware"}[interface]
        raise TactileError(f"cannot open CAN {interface} channel {channel!r}: {exc}; {hint}") from None


@dataclass
class _Assembly:
    """The reading being assembled for one sensor."""

    cur: np.ndarray = field(default_factory=lambda: np.zeros((N_TAXELS, 3), np.uint16))
    have: list = field(default_factory=lambda: [False] * N_TAXELS)
    n: int = 0
    t_host: float = 0.0
    t_dev_ms: float = 0.0

    def reset(self) -> None:
        self.have = [False] * N_TAXELS
        self.n = 0


class XelaSensors:
    """drivers.types.TactileArray over python-can, for any number of sensors (one per controller ID)."""

    def __init__(self, layout: XelaLayout | None = None, *, bus: can.BusABC | None = None,
                 interface: str | None = None, channel: str | None = None, bitrate: int = 1_000_000,
                 tty_baudrate: int = 3_000_000, rate_hz: float = 100.0, clock: Clock | None = None,
                 queue_size: int = 1024, stale_ms: float = 50.0, sync_gap_ms: float | None = None):
        self.layout = layout or XelaLayout()
        if interface is None:       # a passed-in bus: name its interface after its class (VirtualBus -> virtual)
            interface = "socketcan" if bus is None else type(bus).__name__.lower().removesuffix("bus") or "can"
        self.interface = interface
        self.channel = channel if channel is not None else (
            "can0" if bus is None else str(getattr(bus, "channel_info", "") or "bus"))
        self._bus = bus
        self._owns_bus = bus is None
        self._open_args = dict(interface=interface, channel=self.channel, bitrate=bitrate, tty_baudrate=tty_baudrate)
        self._rate = float(rate_hz)
        self._clock = clock or HOST_CLOCK
        self._stale_s = stale_ms / 1000.0
        self._gap_ms = (500.0 / self._rate) if sync_gap_ms is None else float(sync_gap_ms)
        n = self.layout.n_sensors
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._queue: collections.deque[TactileSample] = collections.deque()
        self._queue_size = max(1, int(queue_size))
        self._stats = [StreamStats() for _ in range(n)]
        self._asm = [_Assembly() for _ in range(n)]
        self._prev: list[TactileSample | None] = [None] * n
        self._seq = [0] * n
        self._rate_win = [collections.deque(maxlen=101) for _ in range(n)]
        self._baseline: np.ndarray | None = None
        self._bl_acc: np.ndarray | None = None
        self._bl_cnt: list[int] = []
        self._bl_window = (0.0, 0.0)
        self.bus_counters = {"frames": 0, "error_frames": 0, "remote_frames": 0, "extended_frames": 0,
                             "short_frames": 0, "unknown_id": 0, "taxel_frames": 0, "sync_discarded": 0}
        self._unknown_ids: collections.Counter = collections.Counter()
        self._last_device_ms: float | None = None
        self._last_rx_wall = 0.0
        self._min_dlc = MIN_DLC[self.layout.byte_order]
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._reader_error: BaseException | None = None
        self._running = False

    @classmethod
    def from_config(cls, tactile: dict, clock: Clock | None = None, bus: can.BusABC | None = None,
                    **kwargs) -> "XelaSensors":
        """From the [tactile] table of the rig config (bus= overrides interface/channel, e.g. for a mock)."""
        return cls(XelaLayout.from_config(tactile), bus=bus, interface=tactile["interface"],
                   channel=None if bus is not None else tactile["channel"], bitrate=tactile["bitrate"],
                   tty_baudrate=tactile["tty_baudrate"], rate_hz=tactile["rate_hz"], clock=clock,
                   stale_ms=tactile["stale_ms"], **kwargs)

    # ------------------------------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._running:
            return
        if self._bus is None:
            self._bus = open_bus(**self._open_args)
        try:
            for can_id, data in self.layout.start_frames():
                self._send(can_id, data, "start")
        except TactileError:
            if self._owns_bus:
                self._bus.shutdown()
                self._bus = None
            raise
        self._stop.clear()
        self._reader_error = None
        self._running = True
        self._thread = threading.Thread(target=self._run, name=f"xela-reader-{self.channel}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the reader thread first, then (old firmware) send stop frames, then close a bus we opened."""
        if not self._running and self._thread is None:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=_JOIN_S)
            self._thread = None
        with self._cond:
            self._running = False
            self._cond.notify_all()
        if self._bus is not None:
            for can_id, data in self.layout.stop_frames():
                try:
                    self._send(can_id, data, "stop")
                except TactileError:
                    pass        # the bus may already be gone; stopping must not fail
            if self._owns_bus:
                self._bus.shutdown()
                self._bus = None

    def __enter__(self) -> "XelaSensors":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _send(self, can_id: int, data: bytes, what: str) -> None:
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=0.2)
        except can.CanError as exc:
            raise TactileError(f"cannot send the XELA {what} frame 0x{can_id:03x} on {self.channel}: {exc}") from None

    # ---------------------------------------------------------------------------------------------- reader
    def _run(self) -> None:
        bus = self._bus
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except Exception as exc:        # the bus died under us: surface it to read()
                if not self._stop.is_set():
                    with self._cond:
                        self._reader_error = exc
                        self._cond.notify_all()
                return
            if msg is not None:
                self._handle(msg)

    def _handle(self, msg: can.Message) -> None:
        """Classify one frame (error first), then assemble taxel frames into readings."""
        c = self.bus_counters
        with self._cond:
            c["frames"] += 1
            self._last_device_ms = msg.timestamp * 1000.0
            self._last_rx_wall = time.monotonic()
            if msg.is_error_frame:
                c["error_frames"] += 1
                for st in self._stats:          # a bus error concerns every sensor's data
                    st.errors += 1
                return
            bad = None
            if msg.is_remote_frame:
                bad = "remote_frames"
            elif msg.is_extended_id:
                bad = "extended_frames"
            elif min(msg.dlc, len(msg.data)) < self._min_dlc:
                bad = "short_frames"
            if bad is not None:
                c[bad] += 1
                hit = None if msg.is_extended_id else self.layout.lookup(msg.arbitration_id)
                if hit is not None:
                    self._stats[hit[0]].errors += 1
                return
            hit = self.layout.lookup(msg.arbitration_id)
            if hit is None:
                c["unknown_id"] += 1
                if len(self._unknown_ids) < 64 or msg.arbitration_id in self._unknown_ids:
                    self._unknown_ids[msg.arbitration_id] += 1
                return
            c["taxel_frames"] += 1
            sensor, taxel = hit
            xyz = self.layout.decode_payload(msg.data)
            t_dev = msg.timestamp * 1000.0
            a = self._asm[sensor]
            if a.n and (a.have[taxel] or (self._gap_ms > 0 and t_dev - a.t_dev_ms > self._gap_ms)):
                self._complete_locked(sensor)
            a.cur[taxel] = xyz
            if not a.have[taxel]:
                a.have[taxel] = True
                a.n += 1
            a.t_host = self._clock.now()
            a.t_dev_ms = t_dev
            if a.n == N_TAXELS:
                self._complete_locked(sensor)

    def _complete_locked(self, sensor: int) -> None:
        a = self._asm[sensor]
        missing = N_TAXELS - a.n
        prev = self._prev[sensor]
        if missing:
            if prev is None:                    # joined mid-stream: nothing to fill from yet
                c = self.bus_counters
                c["sync_discarded"] += 1
                a.reset()
                return
            holes = [k for k in range(N_TAXELS) if not a.have[k]]
            a.cur[holes] = prev.xyz.reshape(N_TAXELS, 3)[holes]
        st = self._stats[sensor]
        sample = TactileSample(t_host=a.t_host, t_device_ms=a.t_dev_ms, seq=self._seq[sensor], sensor=sensor,
                               xyz=a.cur.reshape(4, 4, 3).copy(), missing_taxels=missing)
        self._seq[sensor] += 1
        st.received += 1
        st.missing_taxels += missing
        if prev is not None:
            gap_periods = (sample.t_device_ms - prev.t_device_ms) * self._rate / 1000.0
            if gap_periods > 1.5:
                st.dropped += int(round(gap_periods)) - 1
        self._prev[sensor] = sample
        self._rate_win[sensor].append(sample.t_device_ms)
        if self._bl_acc is not None and self._bl_window[0] <= sample.t_host <= self._bl_window[1]:
            self._bl_acc[sensor] += sample.xyz
            self._bl_cnt[sensor] += 1
        if len(self._queue) >= self._queue_size:
            old = self._queue.popleft()
            self._stats[old.sensor].overflowed += 1
        self._queue.append(sample)
        a.reset()
        self._cond.notify_all()

    # ------------------------------------------------------------------------------------------ consumers
    def read(self, timeout_s: float = 1.0) -> TactileSample:
        """Next complete reading of either sensor, oldest first; TactileError after `timeout_s` (wall)."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while not self._queue:
                if self._reader_error is not None:
                    raise TactileError(f"XELA CAN reader on {self.channel} stopped: {self._reader_error}; "
                                       f"check the adapter and restart")
                if not self._running:
                    raise TactileError("XELA sensors are not started: call start() before read()")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TactileError(self._silence_message(timeout_s))
                self._cond.wait(remaining)
            sample = self._queue.popleft()
            if self._clock.now() - sample.t_host > self._stale_s:
                self._stats[sample.sensor].stale += 1
        return sample

    def _silence_message(self, timeout_s: float) -> str:
        c = self.bus_counters
        ctrls = ", ".join(str(i) for i in self.layout.controller_ids)
        head = (f"no XELA reading within {timeout_s:.1f} s on {self.interface} channel {self.channel} "
                f"(controller IDs {ctrls}, {self.layout.id_scheme} layout)")
        if c["frames"] == 0:
            why = ("the bus is silent: check the sensors' power and cable, the bus bitrate (1 Mbit/s) and "
                   "termination")
        elif c["taxel_frames"] == 0 and self._unknown_ids:
            seen = ", ".join(f"0x{i:03x}" for i, _ in self._unknown_ids.most_common(4))
            why = (f"{c['unknown_id']} frames arrived but none with this layout's IDs (seen {seen}); run "
                   f"`rig tactile-probe` to find id_scheme and controller_ids")
        elif c["taxel_frames"] == 0:
            why = (f"only error/remote/extended/short frames arrived ({c['error_frames']} error frames): check the "
                   f"bitrate, termination and [tactile] byte_order")
        else:
            why = "taxel frames arrived earlier but the stream stopped: check the sensors' power and cable"
        return f"{head}: {why}"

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
        n = self.layout.n_sensors
        t0 = self._clock.now()
        t_end = t0 + max(0.0, seconds)
        with self._lock:
            self._bl_acc = np.zeros((n, 4, 4, 3), np.float64)
            self._bl_cnt = [0] * n
            self._bl_window = (t0, t_end)
        self._clock.sleep(seconds)
        # Let the reader catch up with the frames sent up to t_end (bounded in wall time).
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
                raise TactileError(f"no reading from XELA sensor {s} (controller {self.layout.controller_ids[s]}) "
                                   f"during the {seconds:.2f} s baseline on {self.channel}: check that sensor's "
                                   f"cable and controller ID")
        self._baseline = acc / np.asarray(cnt, np.float64)[:, None, None, None]
        return self._baseline.copy()

    # ------------------------------------------------------------------------------------------ reporting
    @property
    def last_device_ms(self) -> float | None:
        """Bus timestamp (ms) of the newest frame the reader received; None before the first."""
        return self._last_device_ms

    def reader_position_s(self) -> float | None:
        """For a simulated clock's consumer probe: how far (bus time, s) the reader has read while frames are
        flowing, None while it is idle (caught up, silent bus or stopped) so it never holds simulated time."""
        if not self._running or self._last_device_ms is None:
            return None
        if time.monotonic() - self._last_rx_wall > _IDLE_WALL_S:
            return None
        return self._last_device_ms / 1000.0

    def measured_rate_hz(self, sensor: int) -> float:
        """Readings per second over the last ~100 readings of `sensor`, on bus time (0.0 before two)."""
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
        return self.layout.n_sensors

    @property
    def nominal_rate_hz(self) -> float:
        return self._rate

    def describe(self) -> list[DeviceInfo]:
        out = []
        for s, ctrl in enumerate(self.layout.controller_ids):
            rate = self.measured_rate_hz(s)
            finger = {0: "left", 1: "right"}.get(s, f"sensor {s}")
            out.append(DeviceInfo(
                kind="tactile", model=f"XELA uSkin 4x4 ({self.layout.id_scheme})",
                address=f"{self.interface}:{self.channel}",
                mode=f"{finger} finger, controller {ctrl}, 16 taxels x XYZ, {self.layout.byte_order} payload, "
                     f"{rate:.1f} Hz measured "
                     f"(nominal {self._rate:g})",
                sdk=f"python-can {can.__version__}",
                extra={"sensor": s, "finger": finger, "controller_id": ctrl, "taxels": N_TAXELS,
                       "id_scheme": self.layout.id_scheme, "byte_order": self.layout.byte_order,
                       "rate_hz": round(rate, 2), "nominal_rate_hz": self._rate}))
        return out


# ================================================================================================ the probe

@dataclass
class ProbedId:
    """What one standard CAN ID carried during a probe."""

    can_id: int
    count: int
    rate_hz: float
    dlcs: tuple[int, ...]
    le: tuple[float, float, float] | None          # mean X, Y, Z decoded little-endian from bytes 0-5
    be: tuple[float, float, float] | None          # mean X, Y, Z decoded big-endian from bytes 1-6
    le_noise: float | None                         # mean over axes of the decode's standard deviation
    be_noise: float | None
    le_fixed_low: int = 0                          # axes whose low byte never changed (a filler byte)
    be_fixed_low: int = 0


@dataclass
class SchemeGuess:
    scheme: str
    controller_ids: list[int]
    explained: int            # IDs seen that belong to these controllers under this scheme
    of: int                   # taxel-sized standard IDs seen in all


@dataclass
class ProbeReport:
    seconds: float
    channel: str
    frames: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    extended_frames: int = 0
    short_frames: int = 0
    ids: list[ProbedId] = field(default_factory=list)
    guesses: list[SchemeGuess] = field(default_factory=list)
    byte_order: str | None = None
    byte_order_evidence: str = ""

    def format(self, max_ids: int = 64) -> str:
        """The report as text for `rig tactile-probe`."""
        lines = [f"listened {self.seconds:.1f} s on {self.channel}: {self.frames} frames ({self.error_frames} error, "
                 f"{self.remote_frames} remote, {self.extended_frames} extended, {self.short_frames} shorter than "
                 f"6 bytes)"]
        if not self.ids:
            lines.append("no standard data frames seen: check power, cable, bitrate (1 Mbit/s) and termination")
            return "\n".join(lines)
        lines.append(f"{'ID':>6} {'rate Hz':>8} {'DLC':>5} {'frames':>7}   {'le X,Y,Z (bytes 0-5)':<26}"
                     f"{'be X,Y,Z (bytes 1-6)':<26}")

        def fmt(v, noise):
            if v is None:
                return "-"
            return f"{v[0]:6.0f} {v[1]:6.0f} {v[2]:6.0f} ±{noise:.0f}"

        for p in self.ids[:max_ids]:
            dlc = "/".join(str(d) for d in p.dlcs)
            lines.append(f"0x{p.can_id:03x} {p.rate_hz:8.1f} {dlc:>5} {p.count:7d}   {fmt(p.le, p.le_noise):<26}"
                         f"{fmt(p.be, p.be_noise):<26}")
        if len(self.ids) > max_ids:
            lines.append(f"... {len(self.ids) - max_ids} more IDs")
        if self.guesses:
            for g in self.guesses:
                lines.append(f"guess: id_scheme = \"{g.scheme}\", controller_ids = {g.controller_ids} "
                             f"(explains {g.explained} of {g.of} IDs)")
            names = {g.scheme for g in self.guesses}
            if {"uSPa44", "XR1844"} <= names:
                ex = self.guesses[0].controller_ids[0]
                lines.append(f"note: uSPa44 and XR1844 use the same IDs with the columns mirrored: press the taxel "
                             f"at row 0, col 0 of controller {ex}; its Z rises on 0x{scheme_id('uSPa44', ex, 0):03x} "
                             f"under uSPa44, on 0x{scheme_id('XR1844', ex, 0):03x} under XR1844")
        else:
            lines.append("guess: no ID scheme explains these IDs: use id_scheme = \"table\" with the IDs above")
        if self.byte_order:
            lines.append(f"guess: byte_order = \"{self.byte_order}\" ({self.byte_order_evidence})")
        else:
            lines.append(f"byte order undecided ({self.byte_order_evidence}): press a taxel and watch which decode "
                         f"moves smoothly")
        return "\n".join(lines)


def _noise(values: list) -> float | None:
    if len(values) < 3:
        return None
    arr = np.asarray(values, np.float64)
    return float(np.mean(arr.std(axis=0)))


def _fixed_low_bytes(values: list) -> int:
    """How many of X, Y, Z kept one low byte over >= 10 frames. Real counts carry a few counts of noise, so a
    frozen low byte means the decode put an unused (constant) payload byte there: the wrong byte order."""
    if len(values) < 10:
        return 0
    arr = np.asarray(values, np.int64) & 0xFF
    return int(np.sum(arr.min(axis=0) == arr.max(axis=0)))


def probe_bus(bus: can.BusABC, seconds: float = 3.0, clock: Clock | None = None,
              wall_limit_s: float | None = None) -> ProbeReport:
    """Listen for `seconds` (bus time, bounded by the rig clock and by `wall_limit_s` of wall time) and report
    every standard ID with its rate, DLCs and both byte-order decodes, plus guesses of the layout."""
    clock = clock or HOST_CLOCK
    rep = ProbeReport(seconds=seconds, channel=str(getattr(bus, "channel_info", "") or "bus"))
    per: dict[int, dict] = {}
    t_end = clock.now() + seconds
    wall_end = time.monotonic() + (wall_limit_s if wall_limit_s is not None else 2.0 * seconds + 2.0)
    first_ts = None
    while time.monotonic() < wall_end:
        msg = bus.recv(timeout=0.05)
        if msg is None:
            if clock.now() >= t_end:
                break
            continue
        if first_ts is None:
            first_ts = msg.timestamp
        if msg.timestamp - first_ts >= seconds:
            break
        rep.frames += 1
        if msg.is_error_frame:
            rep.error_frames += 1
            continue
        if msg.is_remote_frame:
            rep.remote_frames += 1
            continue
        if msg.is_extended_id:
            rep.extended_frames += 1
            continue
        n = min(msg.dlc, len(msg.data))
        if n < 6:
            rep.short_frames += 1
        d = per.setdefault(msg.arbitration_id, {"count": 0, "t0": msg.timestamp, "t1": msg.timestamp,
                                                "dlcs": set(), "le": [], "be": []})
        d["count"] += 1
        d["t1"] = msg.timestamp
        d["dlcs"].add(n)
        data = bytes(msg.data)
        if n >= 6 and len(d["le"]) < 2000:
            d["le"].append((int.from_bytes(data[0:2], "little"), int.from_bytes(data[2:4], "little"),
                            int.from_bytes(data[4:6], "little")))
        if n >= 7 and len(d["be"]) < 2000:
            d["be"].append((int.from_bytes(data[1:3], "big"), int.from_bytes(data[3:5], "big"),
                            int.from_bytes(data[5:7], "big")))
    for can_id in sorted(per):
        d = per[can_id]
        span = d["t1"] - d["t0"]
        rate = (d["count"] - 1) / span if span > 0 and d["count"] > 1 else 0.0
        le = tuple(float(v) for v in np.mean(d["le"], axis=0)) if d["le"] else None
        be = tuple(float(v) for v in np.mean(d["be"], axis=0)) if d["be"] else None
        rep.ids.append(ProbedId(can_id, d["count"], rate, tuple(sorted(d["dlcs"])), le, be,
                                _noise(d["le"]), _noise(d["be"]), _fixed_low_bytes(d["le"]),
                                _fixed_low_bytes(d["be"])))
    _guess_layout(rep)
    return rep


def _guess_layout(rep: ProbeReport) -> None:
    seen = {p.can_id for p in rep.ids if p.dlcs and max(p.dlcs) >= 6}
    for scheme in ("uSPa44", "XR1944", "XR1844"):
        ctrls, explained = [], set()
        for ctrl in range(16):
            ids = {scheme_id(scheme, ctrl, k) for k in range(N_TAXELS)}
            hits = ids & seen
            if len(hits) >= 12:             # a controller, allowing for a few taxels that were not heard
                ctrls.append(ctrl)
                explained |= hits
        if ctrls:
            rep.guesses.append(SchemeGuess(scheme, ctrls, len(explained), len(seen)))
    rep.guesses.sort(key=lambda g: -g.explained)
    long = [p for p in rep.ids if p.count >= 10 and p.le is not None]
    if not long:
        rep.byte_order_evidence = "too few frames per ID to compare the byte orders"
        return
    if all(p.be is None for p in long):
        rep.byte_order, rep.byte_order_evidence = "le", "frames carry 6 data bytes: only bytes 0-5 can hold X, Y, Z"
        return
    axes = 3 * len(long)
    le_fixed = sum(p.le_fixed_low for p in long) / axes
    be_fixed = sum(p.be_fixed_low for p in long if p.be is not None) / axes
    rep.byte_order_evidence = (f"axes with a frozen low byte, i.e. an unused payload byte read as data: "
                               f"le {100 * le_fixed:.0f} %, be {100 * be_fixed:.0f} %")
    if be_fixed - le_fixed >= 0.2:
        rep.byte_order = "le"
    elif le_fixed - be_fixed >= 0.2:
        rep.byte_order = "be"
