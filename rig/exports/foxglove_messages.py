"""One recording row as Foxglove messages: what the MCAP export writes and the live view serves, built once.

A row of a trial (or a row arriving live from the recorder) becomes a list of `Message(topic, schema,
payload, log_time_ns)`; `ChannelSet` logs them on the channels of one `foxglove.Context`, so the same
messages reach whatever sinks that context has: an MCAP file (`foxglove.open_mcap(path, context=ctx)`) or a
WebSocket server (`foxglove.start_server(context=ctx)`). The log time of every message is the capture time of
its data on the rig clock (the `t` column of frames.csv), in integer nanoseconds.

Topics (sensor 0 is the left finger, 1 the right; SIDE is `left` or `right`, AXIS `x`, `y` or `z`):

| topic | schema | what |
| --- | --- | --- |
| `/camera/wrist` | `foxglove.CompressedImage` | the wrist camera frame, our JPEG bytes as they are (`format` "jpeg") |
| `/tactile/SIDE/AXIS` | `foxglove.RawImage` | a 4x4 map of one axis of one sensor, `32FC1`, counts above the trial's pre-contact baseline (raw counts where no baseline is known); row by row from the sensor's top left |
| `/tactile/reading` | JSON `rig.TactileReading` | the full reading: `raw` (2, 4, 4, 3) uint16 counts as nested lists, `age_ms` per sensor, `frame`, `t_capture` |
| `/tactile/optical` | `foxglove.CompressedImage` | instead of the maps and the reading: an optical tactile frame (GelSight, imported data) |
| `/rig/state` | JSON `rig.State` | `gripper_mm`, `z_mm`, `phase` (name), `phase_index` (rig.exports.phases), `frame`, `t_capture` |
| `/monitor/slip` | JSON `rig.Monitor` | the live monitor's `p_slip` and `slip` decision for a frame, `latency_ms`, `t_decision` (log time: the frame's capture time) |
| `/tactile/native` | JSON `rig.TactileSample` | one native-rate (~100 Hz) reading of one sensor: `sensor`, `side`, `seq`, `raw` (4, 4, 3), `t` |
| `/trial` | JSON `rig.Trial` | at a trial's first frame: `object`, `trial`, `label`, `evidence_label`, widths, `flags`, `source_path` (strings) |

In Foxglove: an Image panel on `/camera/wrist` or any tactile map (colour mode "colormap" for the 32FC1
maps), a Plot panel on paths such as `/rig/state.gripper_mm`, `/monitor/slip.p_slip`,
`/tactile/reading.raw[0][1][2][2]`, a Raw Messages panel on `/tactile/reading`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.channels import CompressedImageChannel, RawImageChannel
from foxglove.messages import CompressedImage, RawImage, Timestamp

from rig.exports.phases import phase_index

SENSOR_SIDES = ("left", "right")
AXES = ("x", "y", "z")

TOPIC_CAMERA = "/camera/wrist"
TOPIC_TACTILE_READING = "/tactile/reading"
TOPIC_TACTILE_OPTICAL = "/tactile/optical"
TOPIC_STATE = "/rig/state"
TOPIC_MONITOR = "/monitor/slip"
TOPIC_TACTILE_NATIVE = "/tactile/native"
TOPIC_TRIAL = "/trial"
CAMERA_FRAME_ID = "wrist_camera"

SCHEMA_COMPRESSED_IMAGE = "foxglove.CompressedImage"
SCHEMA_RAW_IMAGE = "foxglove.RawImage"
SCHEMA_TACTILE_READING = "rig.TactileReading"
SCHEMA_STATE = "rig.State"
SCHEMA_MONITOR = "rig.Monitor"
SCHEMA_TACTILE_SAMPLE = "rig.TactileSample"
SCHEMA_TRIAL = "rig.Trial"

_NUMBER = {"type": ["number", "null"]}
JSON_SCHEMAS: dict[str, dict] = {
    SCHEMA_TACTILE_READING: {
        "type": "object", "title": SCHEMA_TACTILE_READING,
        "properties": {"frame": {"type": "integer"}, "t_capture": {"type": "number"},
                       "raw": {"type": "array", "description": "uint16 counts (sensor, row, col, xyz)"},
                       "age_ms": {"type": "array", "items": _NUMBER}}},
    SCHEMA_STATE: {
        "type": "object", "title": SCHEMA_STATE,
        "properties": {"frame": {"type": "integer"}, "t_capture": {"type": "number"}, "gripper_mm": _NUMBER,
                       "z_mm": _NUMBER, "phase": {"type": "string"}, "phase_index": {"type": "integer"}}},
    SCHEMA_MONITOR: {
        "type": "object", "title": SCHEMA_MONITOR,
        "properties": {"frame": {"type": "integer"}, "t_capture": {"type": "number"}, "p_slip": _NUMBER,
                       "slip": {"type": ["boolean", "null"]}, "latency_ms": _NUMBER, "t_decision": _NUMBER}},
    SCHEMA_TACTILE_SAMPLE: {
        "type": "object", "title": SCHEMA_TACTILE_SAMPLE,
        "properties": {"t": {"type": "number"}, "sensor": {"type": "integer"}, "side": {"type": "string"},
                       "seq": {"type": "integer"}, "raw": {"type": "array", "description": "uint16 (row, col, xyz)"}}},
    SCHEMA_TRIAL: {"type": "object", "title": SCHEMA_TRIAL, "additionalProperties": {"type": "string"}},
}


def tactile_map_topic(sensor: int, axis: str) -> str:
    return f"/tactile/{sensor_side(sensor)}/{axis}"


def sensor_side(sensor: int) -> str:
    return SENSOR_SIDES[sensor] if 0 <= sensor < len(SENSOR_SIDES) else f"sensor{sensor}"


def seconds_to_ns(t: float) -> int:
    """Rig-clock seconds -> integer nanoseconds, through whole microseconds (frames.csv keeps 6 decimals, and
    a Unix time in float seconds is exact to the microsecond but not to the nanosecond)."""
    return int(round(float(t) * 1e6)) * 1000


@dataclass(frozen=True)
class Message:
    """One message for a Foxglove sink. payload: a foxglove.messages object for foxglove.* schemas, else a
    JSON-ready dict."""

    topic: str
    schema: str
    payload: object
    log_time_ns: int


@dataclass(frozen=True)
class FrameRow:
    """What one 30 Hz recording row holds, as the recorder or a trial on disk gives it.

    tactile: uint16 (S, 4, 4, 3) raw counts; baseline: float (S, 4, 4, 3) pre-contact counts, for the maps;
    tactile_jpeg: an optical tactile frame instead of tactile."""

    frame: int
    t_capture: float
    jpeg: bytes | None
    gripper_mm: float
    z_mm: float
    phase: str
    tactile: np.ndarray | None = None
    tactile_age_ms: tuple[float, ...] = ()
    baseline: np.ndarray | None = None
    tactile_jpeg: bytes | None = None


def _timestamp(t: float) -> Timestamp:
    ns = seconds_to_ns(t)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _num(v) -> float | None:
    """JSON has no NaN: a missing value is null."""
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def frame_messages(row: FrameRow) -> list[Message]:
    """Every message of one row: camera, tactile maps and reading (or the optical frame), rig state."""
    ns = seconds_to_ns(row.t_capture)
    out: list[Message] = []
    if row.jpeg is not None:
        out.append(Message(TOPIC_CAMERA, SCHEMA_COMPRESSED_IMAGE,
                           CompressedImage(timestamp=_timestamp(row.t_capture), frame_id=CAMERA_FRAME_ID,
                                           data=bytes(row.jpeg), format="jpeg"), ns))
    if row.tactile is not None:
        out += tactile_map_messages(row.tactile, row.t_capture, row.baseline)
        out.append(Message(TOPIC_TACTILE_READING, SCHEMA_TACTILE_READING,
                           {"frame": int(row.frame), "t_capture": float(row.t_capture),
                            "raw": np.asarray(row.tactile, dtype=np.uint16).tolist(),
                            "age_ms": [_num(a) for a in row.tactile_age_ms]}, ns))
    if row.tactile_jpeg is not None:
        out.append(Message(TOPIC_TACTILE_OPTICAL, SCHEMA_COMPRESSED_IMAGE,
                           CompressedImage(timestamp=_timestamp(row.t_capture), frame_id="tactile",
                                           data=bytes(row.tactile_jpeg), format="jpeg"), ns))
    out.append(Message(TOPIC_STATE, SCHEMA_STATE,
                       {"frame": int(row.frame), "t_capture": float(row.t_capture),
                        "gripper_mm": _num(row.gripper_mm), "z_mm": _num(row.z_mm), "phase": row.phase,
                        "phase_index": phase_index(row.phase)}, ns))
    return out


def tactile_map_messages(tactile: np.ndarray, t_capture: float, baseline: np.ndarray | None = None) -> list[Message]:
    """A 4x4 32FC1 image per sensor and axis: counts above the baseline (raw counts without one)."""
    reading = np.asarray(tactile, dtype=np.float32)
    if baseline is not None:
        reading = reading - np.asarray(baseline, dtype=np.float32)
    ns = seconds_to_ns(t_capture)
    stamp = _timestamp(t_capture)
    out = []
    for s in range(reading.shape[0]):
        rows, cols = reading.shape[1:3]
        for a, axis in enumerate(AXES):
            plane = np.ascontiguousarray(reading[s, :, :, a], dtype="<f4")
            out.append(Message(tactile_map_topic(s, axis), SCHEMA_RAW_IMAGE,
                               RawImage(timestamp=stamp, frame_id=f"tactile_{sensor_side(s)}", width=cols,
                                        height=rows, encoding="32FC1", step=4 * cols, data=plane.tobytes()), ns))
    return out


def monitor_message(frame: int, t_capture: float, p_slip: float | None, slip: bool | None,
                    latency_ms: float | None = None, t_decision: float | None = None) -> Message:
    """The monitor's output for one frame (a row of monitor.csv, or a live decision)."""
    return Message(TOPIC_MONITOR, SCHEMA_MONITOR,
                   {"frame": int(frame), "t_capture": float(t_capture), "p_slip": _num(p_slip),
                    "slip": None if slip is None else bool(slip), "latency_ms": _num(latency_ms),
                    "t_decision": _num(t_decision)}, seconds_to_ns(t_capture))


def tactile_native_message(t: float, sensor: int, seq: int, xyz: np.ndarray) -> Message:
    """One native-rate reading of one sensor (a row of tactile_raw.npz, or a live tactile sample)."""
    return Message(TOPIC_TACTILE_NATIVE, SCHEMA_TACTILE_SAMPLE,
                   {"t": float(t), "sensor": int(sensor), "side": sensor_side(int(sensor)), "seq": int(seq),
                    "raw": np.asarray(xyz, dtype=np.uint16).tolist()}, seconds_to_ns(t))


def trial_message(info: dict[str, str], t_start: float) -> Message:
    """Which trial begins at t_start (its object, labels, widths, source), for a log holding several."""
    return Message(TOPIC_TRIAL, SCHEMA_TRIAL, {k: str(v) for k, v in info.items()}, seconds_to_ns(t_start))


class ChannelSet:
    """The channels of one foxglove.Context, each made on its topic's first message, that log Messages.

    Not thread-safe: one producer thread logs through it (the SDK's channels themselves are)."""

    def __init__(self, context: foxglove.Context):
        self.context = context
        self._channels: dict[str, object] = {}

    def channel(self, topic: str, schema: str):
        ch = self._channels.get(topic)
        if ch is None:
            if schema == SCHEMA_COMPRESSED_IMAGE:
                ch = CompressedImageChannel(topic, context=self.context)
            elif schema == SCHEMA_RAW_IMAGE:
                ch = RawImageChannel(topic, context=self.context)
            elif schema in JSON_SCHEMAS:
                ch = foxglove.Channel(topic, message_encoding="json", context=self.context,
                                      schema=foxglove.Schema(name=schema, encoding="jsonschema",
                                                             data=json.dumps(JSON_SCHEMAS[schema]).encode()))
            else:
                raise ValueError(f"no channel type for schema {schema!r} (topic {topic})")
            self._channels[topic] = ch
        return ch

    def log(self, message: Message) -> None:
        self.channel(message.topic, message.schema).log(message.payload, log_time=message.log_time_ns)

    def log_all(self, messages) -> None:
        for m in messages:
            self.log(m)

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
