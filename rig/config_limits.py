"""What each config key may hold: the allowed range of every number and the choices of every enumerated
string, defined once here and checked by rig.config before anything moves.

Why a table: a lift of -30 mm, a camera queue of 0 frames or a tactile rate of 0 Hz all type-check, and each
drives the robot into the table, hangs a reader or divides by zero far from the config. One row per key keeps
the limit, the check and the message (`rig config limits`, the error naming the key and its range) in one
place. Ranges use interval notation: "(0, 100]" is 0 < value <= 100, "[0, inf)" is value >= 0. A range on a
list applies to every element. Keys that depend on each other (the gripper table, the crop inside the image,
the grasp pose inside the safety workspace, stable_trials <= trials) are checked by rig.config.validate on
top of these.

The hardware bounds come from the devices' documented limits (xArm 7: 1000 mm/s and 50000 mm/s^2 TCP, gripper
speed 1-5000 and position -10..850; D455 colour: up to 90 fps; CAN: 1 Mbit/s, 29-bit IDs); the protocol bounds
are what a grasp-lift on this rig can mean (a lift up to 100 mm, waits up to a minute).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """An interval of allowed numbers; an unbounded side is +-inf."""

    lo: float
    hi: float
    lo_open: bool
    hi_open: bool

    @classmethod
    def parse(cls, text: str) -> "Range":
        """"(0, 100]" -> Range(0, 100, lo_open=True, hi_open=False)."""
        text = text.strip()
        lo, hi = (float(part) for part in text[1:-1].split(","))
        return cls(lo, hi, text[0] == "(", text[-1] == ")")

    def holds(self, value: float) -> bool:
        if isinstance(value, float) and math.isnan(value):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def describe(self, name: str) -> str:
        """The range as an inequality on `name`: "0 < lift_mm <= 100", "seed >= 0"."""
        lo_op, hi_op = ("<" if self.lo_open else "<="), ("<" if self.hi_open else "<=")
        if math.isinf(self.lo) and math.isinf(self.hi):
            return f"{name} is any number"
        if math.isinf(self.hi):
            return f"{name} {'>' if self.lo_open else '>='} {_num(self.lo)}"
        if math.isinf(self.lo):
            return f"{name} {hi_op} {_num(self.hi)}"
        return f"{_num(self.lo)} {lo_op} {name} {hi_op} {_num(self.hi)}"


def _num(v: float) -> str:
    return f"{v:g}" if abs(v) < 1e7 else str(int(v))


# section -> key -> "interval" (numbers, every element of a list) or a tuple of allowed strings.
LIMITS: dict[str, dict[str, str | tuple[str, ...]]] = {
    "arm": {
        "report_type": ("rich", "real"),
        "connect_timeout_s": "(0, 60]",
        "command_timeout_s": "(0, 60]",
        "max_speed_mm_s": "(0, 1000]",
        "max_acc_mm_s2": "(0, 50000]",
    },
    "gripper": {
        "table_pos": "[-10, 850]",
        "table_mm": "[0, 200]",
        "max_opening_mm": "(0, 200]",
        "speed": "[1, 5000]",
        "force_limit_n": "(0, 200]",
        "timeout_s": "(0, 120]",
    },
    "camera": {
        "width": "[1, 4096]",
        "height": "[1, 4096]",
        "fps": "[1, 90]",
        "crop": "[0, 4096]",
        "out_width": "[1, 4096]",
        "out_height": "[1, 4096]",
        "queue_size": "[1, 1024]",
        "exposure_us": "[0, 1000000]",
        "start_timeout_s": "(0, 60]",
    },
    "tactile": {
        "interface": ("socketcan", "slcan", "pcan", "virtual", "replay", "xela_server"),
        "bitrate": "[10000, 1000000]",
        "tty_baudrate": "[9600, 12000000]",
        "id_scheme": ("uSPa44", "XR1944", "XR1844", "table"),
        "id_table": "[0, 536870911]",
        "byte_order": ("le", "be"),
        "controller_ids": "[0, 255]",
        "rate_hz": "(0, 1000]",
        "stale_ms": "(0, 10000]",
        "baseline_s": "(0, 60]",
    },
    "protocol": {
        "grasp_pose": "[-1000, 1000]",
        "approach_height_mm": "(0, 300]",
        "lift_mm": "(0, 100]",
        "move_speed_mm_s": "(0, 1000]",
        "move_acc_mm_s2": "(0, 50000]",
        "lift_speed_mm_s": "(0, 1000]",
        "lift_acc_mm_s2": "(0, 50000]",
        "open_margin_mm": "[0, 50]",
        "close_speed": "[1, 5000]",
        "settle_s": "[0, 60]",
        "hold_s": "[0, 60]",
        "pre_roll_s": "[0, 60]",
        "trials": "[1, 10000]",
        "stable_trials": "[0, 10000]",
        "motion_margin_s": "(0, 60]",
    },
    "recording": {
        "fps": "(0, 90]",
        "valid_frames_min": "[1, 10000]",
        "max_dropped_frames": "[0, inf)",
        "max_tactile_age_p95_ms": "(0, 10000]",
        "max_missing_taxel_frac": "[0, 1]",
        "max_requeues": "[0, 100]",
        "stream_loss_frames": "[1, 1000]",
    },
    "evidence": {
        "px_per_mm": "[0, 1000]",
        "gripper_axis_x": "[0, 4096]",
        "pad_rows": "[0, 4096]",
        "slip_displacement_mm": "(0, 100]",
        "tactile_shift_taxels": "(0, 4]",
    },
    "safety": {
        "workspace_min": "[-2000, 2000]",
        "workspace_max": "[-2000, 2000]",
    },
    "sim": {
        "speed": "(0, 10000]",
        "seed": "[0, 9223372036854775807]",
        "tactile": ("can", "xela_server"),
        "arm": ("inprocess", "protocol"),
    },
}


def limit(section: str, key: str) -> Range | tuple[str, ...] | None:
    """The parsed limit of [section] key (None for keys without one: names, addresses, paths, flags)."""
    spec = LIMITS.get(section, {}).get(key)
    return Range.parse(spec) if isinstance(spec, str) else spec


def describe(section: str, key: str, name: str | None = None) -> str | None:
    """"0 < lift_mm <= 100", "one of: le, be", or None; `name` replaces the key in the inequality."""
    spec = limit(section, key)
    if spec is None:
        return None
    if isinstance(spec, tuple):
        return "one of: " + ", ".join(spec)
    return spec.describe(name or key)
