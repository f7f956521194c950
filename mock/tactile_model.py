"""Physics of the XELA taxel signals: per-taxel forces (newtons) on each finger's pad from a WorldSnapshot.

Pad frame (each sensor looks at the object from its own finger; sensor 0 = left, 1 = right):
* rows run along the gravity axis: row 0 is at the fingertip end, nearest the table, row 3 nearest the
  gripper; v = height above the pad's bottom edge (0..pad_height_mm), taxel pitch = pad_height_mm / 4.
* columns run across the finger; u = 0 at the pad centre. The right sensor is mounted facing the left one, so
  its columns (and its X sign) are mirrored in the world; its rows and Y are not.
* output channels per taxel: X = tangential force across the finger, Y = tangential force along the gravity
  axis (+ = toward the gripper, i.e. up), Z = normal force. Forces are those the object exerts on the skin:
  an object held up by friction drags the skin down, so lifting gives negative Y on both sensors.

Contact (a Winkler foundation: local pressure proportional to local penetration): the object surface near
the pad is a quadric whose gap to the pad plane is `gap(u, v)`; with per-finger indentation d = squeeze / 2,
pressure ~ max(0, d + min(gap) - gap) over the pad points that overlap the object vertically (its bottom at
object_z_mm, top at object_z_mm + height_mm), so the closest part of the object always touches. The total is
scaled to the world's normal force, which the world computes from its own contact law.
* sphere: radius width/2 around its equator (true geometry); the patch grows as sqrt(2 R d).
* cylinder (axis vertical): radius width/2 across the finger, so a strip along the vertical axis; along the
  axis a gentle crown (radius CYLINDER_CROWN_MM) around the point the pad closed on.
* prism: a flat face with a slight crown (radius PRISM_CROWN_MM): it covers the pad, densest where it first
  touched.
* composite: 2-4 rounded lobes, deterministic per object name (crc32), around the first contact point.
No daily object is flat at the pad's scale; tying the crown to the point of first contact is what makes the
pressure pattern ride with the object: when it slips by rel_disp_mm the pressure centre travels down the
pad by the same amount (a hold leaves it in place). Soft objects (low stiffness, large squeeze) indent
deeper, so the same normal force spreads over more taxels with a lower peak: weak, spread-out readings.

Shear: the world's per-finger friction force (shear_n, + = holding the object up) is shared among taxels in
proportion to their normal force. While the object slips, the skin sticks and releases: the tangential force
follows a sawtooth in the slip distance (period STICK_SLIP_MM, dropping by STICK_SLIP_DROP of its value).
"""
from __future__ import annotations

import zlib
from functools import lru_cache

import numpy as np

from mock.world import WorldSnapshot

ROWS = COLS = 4
SUB = 4                         # sub-samples per taxel and axis for the pressure integral
CYLINDER_CROWN_MM = 40.0        # curvature radius along a cylinder's axis around the first-contact point
PRISM_CROWN_MM = 150.0          # curvature radius of a "flat" prism face
STICK_SLIP_MM = 1.0             # slip distance per stick-slip cycle
STICK_SLIP_DROP = 0.4           # fraction of the tangential force released at each slip event


@lru_cache(maxsize=256)
def composite_lobes(name: str) -> np.ndarray:
    """(K, 5) rows of (u0, v0, r_u, r_v, depth) in mm: the rounded lobes of a composite object, deterministic per
    object name. Lobe 0 sits at the first contact point; the others around it, set back by `depth`."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    k = int(rng.integers(2, 5))
    lobes = [(0.0, 0.0, float(rng.uniform(8, 25)), float(rng.uniform(8, 25)), 0.0)]
    for _ in range(k - 1):
        lobes.append((float(rng.uniform(-9, 9)), float(rng.uniform(-10, 10)), float(rng.uniform(5, 20)),
                      float(rng.uniform(5, 20)), float(rng.uniform(0.2, 1.5))))
    return np.asarray(lobes)


class TactileModel:
    """Per-taxel (X, Y, Z) forces in newtons for each finger sensor, from a world snapshot."""

    def __init__(self, pad_height_mm: float = 24.0, pad_width_mm: float | None = None):
        self.pad_height_mm = float(pad_height_mm)
        self.pad_width_mm = float(pad_width_mm or pad_height_mm)
        pv, pu = self.pad_height_mm / ROWS, self.pad_width_mm / COLS
        # Sub-sample centres, shape (ROWS*SUB, COLS*SUB): v up from the pad bottom, u across from the centre.
        v = (np.arange(ROWS * SUB) + 0.5) * pv / SUB
        u = (np.arange(COLS * SUB) + 0.5) * pu / SUB - self.pad_width_mm / 2
        self._v, self._u = np.meshgrid(v, u, indexing="ij")
        self._first_contact_v = self.pad_height_mm / 2      # the pad centre closes on the object first

    # ------------------------------------------------------------------------------------------ geometry
    def _gap(self, snap: WorldSnapshot, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Distance (mm) from the undeformed object surface to the pad plane, at pad points (u, v)."""
        obj = snap.obj
        if obj.category == "sphere":
            r = obj.width_mm / 2
            v_eq = snap.object_z_mm + obj.height_mm / 2 - snap.pad_bottom_z_mm
            return (u ** 2 + (v - v_eq) ** 2) / (2 * r)
        v_c = self._first_contact_v - snap.rel_disp_mm      # the first-contact point rides with the object
        dv = v - v_c
        if obj.category == "cylinder":
            return u ** 2 / obj.width_mm + dv ** 2 / (2 * CYLINDER_CROWN_MM)
        if obj.category == "prism":
            return (u ** 2 + dv ** 2) / (2 * PRISM_CROWN_MM)
        lobes = composite_lobes(obj.name)
        du = u[..., None] - lobes[:, 0]
        dvl = dv[..., None] - lobes[:, 1]
        gaps = du ** 2 / (2 * lobes[:, 2]) + dvl ** 2 / (2 * lobes[:, 3]) + lobes[:, 4]
        return gaps.min(axis=-1)

    def normal_distribution(self, snap: WorldSnapshot, sensor: int) -> np.ndarray:
        """(ROWS, COLS) share of the normal force carried by each taxel (sums to 1 in contact, else zeros)."""
        out = np.zeros((ROWS, COLS))
        if not snap.in_contact or snap.normal_n <= 0:
            return out
        h_obj = self._v + snap.pad_bottom_z_mm - snap.object_z_mm      # height on the object
        on_obj = (h_obj >= 0) & (h_obj <= snap.obj.height_mm)
        if not on_obj.any():
            return out
        # Lateral offset of the object from the pad centre, in this sensor's u (mirrored for the right one).
        du = snap.object_xy[0] - snap.tcp_pose[0]
        u_world = self._u if sensor % 2 == 0 else -self._u
        gap = self._gap(snap, u_world - du, self._v)
        depth = max(snap.squeeze_mm, 0.0) / 2 + float(gap[on_obj].min())
        p = np.where(on_obj, np.maximum(depth - gap, 0.0), 0.0)
        total = p.sum()
        if total <= 0:
            return out
        return p.reshape(ROWS, SUB, COLS, SUB).sum(axis=(1, 3)) / total

    # ----------------------------------------------------------------------------------------------- forces
    def tangential_n(self, snap: WorldSnapshot) -> float:
        """Per-finger friction force on the object (+ = up), with the skin's stick-slip while slipping."""
        if not snap.in_contact:
            return 0.0
        shear = snap.shear_n
        if snap.slipping:
            phase = (abs(snap.rel_disp_mm) / STICK_SLIP_MM) % 1.0
            shear *= (1.0 - STICK_SLIP_DROP) + STICK_SLIP_DROP * phase
        return shear

    def forces(self, snap: WorldSnapshot, sensor: int) -> np.ndarray:
        """(4, 4, 3) per-taxel (X, Y, Z) forces in newtons on `sensor`'s skin."""
        share = self.normal_distribution(snap, sensor)
        out = np.zeros((ROWS, COLS, 3))
        if not share.any():
            return out
        out[..., 2] = snap.normal_n * share
        out[..., 1] = -self.tangential_n(snap) * share      # the object drags the skin down when held up
        return out
