"""Preset grasp widths around an object's critical width p_c, so that stable and slip labels balance.

Spread rule (offsets from p_c, in mm):
* The nearest width on either side lies `2 * tolerance` from p_c (never closer than the calibration's
  tolerance: the calibrated p_c itself is only known to within the tolerance, and per-grasp friction varies a
  little, so widths right at the tolerance would often get the wrong label).
* Offsets grow linearly from there to `spread_mm` (default 5 mm): d_i = d0 + (spread - d0) * i / (n - 1).
* Stable widths: p_c - d_i (clipped at 0, the gripper's fully closed end; any duplicate is dropped).
* Slip widths: p_c + d_i, kept below `object width - contact_mm` when there is room for them there, so the
  fingers still touch the object and the slip is a real slip, not a miss; when p_c is too close to the
  object width for that, they spread above it, up to the max opening.
Every width lies in [0, max_opening_mm]; an override (`--widths`) is checked against that range.
"""
from __future__ import annotations

import math

from protocols.hooks import ProtocolError
from protocols.trial_files import SLIP, STABLE

DEFAULT_SPREAD_MM = 5.0
CONTACT_MM = 0.5


def _offsets(n: int, d0: float, d1: float) -> list[float]:
    if n <= 0:
        return []
    if n == 1:
        return [d0]
    return [d0 + (d1 - d0) * i / (n - 1) for i in range(n)]


def schedule(critical_mm: float, n_stable: int, n_slip: int, tolerance_mm: float, max_opening_mm: float,
             object_width_mm: float | None = None, spread_mm: float = DEFAULT_SPREAD_MM) -> list[float]:
    """The preset widths (stable ones first, each list ascending in offset), rounded to 0.01 mm."""
    if not (math.isfinite(critical_mm) and 0.0 <= critical_mm <= max_opening_mm):
        raise ProtocolError(f"critical width {critical_mm} mm lies outside the gripper's range 0-{max_opening_mm:g} mm;"
                            f" recalibrate it with `rig calibrate-critical-width`")
    d0 = max(2.0 * tolerance_mm, 0.1)
    d1 = max(spread_mm, d0)
    stable = []
    for d in _offsets(n_stable, d0, d1):
        w = round(max(0.0, critical_mm - d), 2)
        if w not in stable:
            stable.append(w)
    if len(stable) < n_stable:
        # Near the closed end: spread what is left evenly over [0, p_c - d0].
        top = critical_mm - d0
        if top < 0:
            raise ProtocolError(f"critical width {critical_mm:.2f} mm leaves no room for stable widths "
                                f"{d0:g} mm below it")
        stable = [round(top * (1 - i / max(1, n_stable - 1)), 2) for i in range(n_stable)] if n_stable > 1 \
            else [round(top, 2)]
    upper = max_opening_mm
    if object_width_mm is not None and object_width_mm - CONTACT_MM - critical_mm >= d0:
        upper = min(upper, object_width_mm - CONTACT_MM)
    d1_slip = min(d1, upper - critical_mm)
    if n_slip and d1_slip < d0:
        raise ProtocolError(f"critical width {critical_mm:.2f} mm is within {d0:g} mm of the max opening "
                            f"{max_opening_mm:g} mm: no room for slip widths")
    slip = [round(critical_mm + d, 2) for d in _offsets(n_slip, d0, d1_slip)]
    return stable + slip


def parse_widths(text: str, max_opening_mm: float) -> list[float]:
    """`--widths 30,31.5,40` -> [30.0, 31.5, 40.0]; ProtocolError (a ValueError) names the bad entry."""
    out = []
    for part in str(text).replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        try:
            w = float(part)
        except ValueError:
            raise ProtocolError(f"--widths: {part!r} is not a number (give widths in mm, e.g. --widths 30,31.5,40)") \
                from None
        out.append(check_range(w, max_opening_mm))
    if not out:
        raise ProtocolError("--widths: no widths given (e.g. --widths 30,31.5,40)")
    return out


def check_range(width_mm: float, max_opening_mm: float) -> float:
    if not (math.isfinite(width_mm) and 0.0 <= width_mm <= max_opening_mm):
        raise ProtocolError(f"width {width_mm:g} mm is out of range: the gripper opens 0-{max_opening_mm:g} mm "
                            f"([gripper] max_opening_mm)")
    return float(width_mm)


def label_for(width_mm: float, critical_mm: float) -> int:
    """The paper's rule: STABLE iff the commanded opening is at most the critical width, else SLIP."""
    return STABLE if width_mm <= critical_mm else SLIP


def split_counts(trials: int, cfg_trials: int, cfg_stable: int) -> tuple[int, int]:
    """(stable, slip) for `trials` trials, in the config's proportion (10/20 by default)."""
    n_stable = round(trials * cfg_stable / cfg_trials) if cfg_trials else trials // 2
    return int(n_stable), int(trials - n_stable)
