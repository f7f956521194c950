"""Trapezoidal motion profiles: how the simulated arm and gripper move in time, with speed and acceleration
limits, so that a commanded motion takes as long as it would on the robot."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trapezoid:
    """Straight-line motion from `start` to `end` (any dimension) starting at `t0`, with a trapezoidal (or
    triangular) speed profile along the path."""

    start: np.ndarray
    end: np.ndarray
    t0: float
    v_max: float
    a_max: float

    def __post_init__(self):
        # The physics steps at 500 Hz and asks every motion where it is several times a step, so the norm and
        # the phases are derived once here (what that saved: docs/BENCHMARKS.md, "Figures behind code choices").
        length = float(np.linalg.norm(self.end - self.start))
        unit = (self.end - self.start) / length if length > 0 else np.zeros_like(self.start, dtype=float)
        object.__setattr__(self, "_length", length)
        object.__setattr__(self, "_unit", unit)
        object.__setattr__(self, "_phase_times", self._solve_phases(length))

    @property
    def length(self) -> float:
        return self._length

    def _solve_phases(self, d: float) -> tuple[float, float, float]:
        """(accel time, cruise time, peak speed) for a path of length d."""
        v, a = self.v_max, self.a_max
        t_acc = v / a
        d_acc = 0.5 * a * t_acc ** 2
        if 2 * d_acc >= d:          # triangular
            t_acc = math.sqrt(d / a)
            return t_acc, 0.0, a * t_acc
        return t_acc, (d - 2 * d_acc) / v, v

    @property
    def duration(self) -> float:
        if self._length == 0:
            return 0.0
        t_acc, t_cruise, _ = self._phase_times
        return 2 * t_acc + t_cruise

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def distance(self, t: float) -> tuple[float, float, float]:
        """(distance along the path, speed, acceleration) at time t."""
        d = self._length
        if d == 0 or t <= self.t0:
            return 0.0, 0.0, 0.0
        t_acc, t_cruise, v_peak = self._phase_times
        a = self.a_max
        tau = t - self.t0
        if tau < t_acc:
            return 0.5 * a * tau ** 2, a * tau, a
        if tau < t_acc + t_cruise:
            return 0.5 * a * t_acc ** 2 + v_peak * (tau - t_acc), v_peak, 0.0
        if tau < 2 * t_acc + t_cruise:
            tr = 2 * t_acc + t_cruise - tau
            return d - 0.5 * a * tr ** 2, a * tr, -a
        return d, 0.0, 0.0

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) vectors at time t."""
        s, v, a = self.distance(t)
        if self._length == 0:
            z = np.zeros_like(self.start)
            return self.start.copy(), z, z
        u = self._unit
        return self.start + u * s, u * v, u * a


def hold(position, t0: float) -> Trapezoid:
    p = np.asarray(position, dtype=float)
    return Trapezoid(p, p.copy(), t0, 1.0, 1.0)
