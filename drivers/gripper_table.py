"""Gripper opening calibration: SDK position units <-> finger opening in millimetres.

The xArm Gripper (G1) SDK speaks positions 0 (closed) .. 850 (open) and publishes no millimetre formula, so the
mapping is a measured table ([gripper] table_pos / table_mm in the config), interpolated piecewise-linearly.
Both columns must increase strictly, which makes the mapping invertible. Positions the SDK reports slightly
beyond the table are clamped when converted to mm; a commanded opening outside the table is refused (the
caller must never send a position the table does not cover).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from typing import Sequence


class GripperRangeError(ValueError):
    """A commanded opening (or position) lies outside the calibration table."""


class GripperTable:
    """Piecewise-linear map between SDK gripper positions and finger openings (mm)."""

    def __init__(self, pos_points: Sequence[float], mm_points: Sequence[float]):
        pos = [float(p) for p in pos_points]
        mm = [float(m) for m in mm_points]
        if len(pos) != len(mm) or len(pos) < 2:
            raise ValueError(f"gripper table needs the same number (>= 2) of positions and openings "
                             f"(got {len(pos)} and {len(mm)})")
        if not all(math.isfinite(v) for v in pos + mm):
            raise ValueError("gripper table values must be finite numbers")
        for name, col in (("table_pos", pos), ("table_mm", mm)):
            if any(b <= a for a, b in zip(col, col[1:])):
                raise ValueError(f"gripper table {name} must increase strictly: {col}")
        self.pos_points = tuple(pos)
        self.mm_points = tuple(mm)

    @classmethod
    def from_config(cls, gripper_cfg: dict) -> "GripperTable":
        """From the config's [gripper] table (keys table_pos, table_mm)."""
        return cls(gripper_cfg["table_pos"], gripper_cfg["table_mm"])

    @property
    def mm_range(self) -> tuple[float, float]:
        return self.mm_points[0], self.mm_points[-1]

    @property
    def pos_range(self) -> tuple[float, float]:
        return self.pos_points[0], self.pos_points[-1]

    @staticmethod
    def _interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
        i = min(max(bisect_right(xs, x) - 1, 0), len(xs) - 2)
        x0, x1, y0, y1 = xs[i], xs[i + 1], ys[i], ys[i + 1]
        return y0 + (y1 - y0) * (x - x0) / (x1 - x0)

    def to_mm(self, pos: float, clamp: bool = True) -> float:
        """Opening (mm) for an SDK position. Positions beyond the table are clamped (the SDK may report a few
        units past its ends), or refused with clamp=False."""
        lo, hi = self.pos_range
        pos = float(pos)
        if not math.isfinite(pos):
            raise GripperRangeError(f"gripper position {pos} is not a number")
        if not lo <= pos <= hi:
            if not clamp:
                raise GripperRangeError(f"gripper position {pos:g} is outside the calibration table "
                                        f"[{lo:g}, {hi:g}]")
            pos = min(max(pos, lo), hi)
        return self._interp(pos, self.pos_points, self.mm_points)

    def to_pos(self, opening_mm: float, clamp: bool = False) -> float:
        """SDK position for an opening (mm). Openings outside the table are refused unless clamp=True."""
        lo, hi = self.mm_range
        mm = float(opening_mm)
        if not math.isfinite(mm):
            raise GripperRangeError(f"gripper opening {mm} is not a number")
        if not lo <= mm <= hi:
            if not clamp:
                raise GripperRangeError(f"gripper opening {mm:g} mm is outside the calibration table "
                                        f"[{lo:g}, {hi:g}] mm ([gripper] table_mm)")
            mm = min(max(mm, lo), hi)
        return self._interp(mm, self.mm_points, self.pos_points)

    def __repr__(self) -> str:
        return f"GripperTable(pos={list(self.pos_points)}, mm={list(self.mm_points)})"
