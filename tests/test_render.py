"""The eye-in-hand renderer: a slipping object moves down relative to the fingers, a held one does not, the
table recedes as the arm lifts, and frames differ only by (seeded) noise."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mock.catalog import load_catalog
from mock.render import (CAMERA, build_sprite, finger_layout, finger_plane_px_per_mm, render_eye_in_hand)
from mock.simclock import SimClock
from mock.world import World

W, H = 1280, 720
CATALOG = load_catalog()


def _grasp_and_lift(name: str, slip: bool):
    """Snapshots (closed on the object, top of a 30 mm lift) for a grasp that slips or holds."""
    obj = CATALOG[name]
    clock = SimClock(speed=float("inf"))
    world = World(obj, clock)
    world.start()
    clock.start()
    try:
        world.place_object()
        pose = world.geometry.grasp_pose()
        clock.wait_until(world.arm.move_linear(pose, 200.0, 2000.0) + 0.05)
        pc = obj.critical_opening_mm()
        opening = pc + 0.6 * (obj.width_mm - pc) if slip else pc - 4.0
        world.gripper.command(opening, 100.0)
        clock.wait_until(clock.now() + 1.0)
        closed = world.snapshot()
        up = list(pose)
        up[2] += 30.0
        clock.wait_until(world.arm.move_linear(up, 40.0, 400.0) + 0.3)
        lifted = world.snapshot()
    finally:
        clock.stop()
    assert closed.in_contact
    return closed, lifted


def _without_object(snap):
    """The same view with the object far below the picture (for an exact object mask)."""
    return dataclasses.replace(snap, object_z_mm=-1.0e4)


def _object_mask(snap, seed=3):
    img = render_eye_in_hand(snap, W, H, np.random.default_rng(seed))
    empty = render_eye_in_hand(_without_object(snap), W, H, np.random.default_rng(seed))
    return np.abs(img.astype(int) - empty).sum(axis=2) > 30


def _bottom_row(mask: np.ndarray, lay) -> int:
    """Lowest object row in the columns between the pads."""
    cols = slice(int(lay.left_inner_u) + 4, int(lay.right_inner_u) - 4)
    rows = np.nonzero(mask[:, cols].any(axis=1))[0]
    assert len(rows), "object not visible"
    return int(rows.max())


@pytest.mark.parametrize("name", ["can", "tennis_ball"])
def test_slipping_object_moves_down_relative_to_fingers(name):
    closed, lifted = _grasp_and_lift(name, slip=True)
    assert lifted.rel_disp_mm > 20.0                     # the world says it slipped
    lay0 = finger_layout(W, H, closed.gripper_mm)
    lay1 = finger_layout(W, H, lifted.gripper_mm)
    assert lay0.pad_bottom_v == lay1.pad_bottom_v        # fingers fixed in the view
    moved_px = _bottom_row(_object_mask(lifted), lay1) - _bottom_row(_object_mask(closed), lay0)
    expected = (lifted.rel_disp_mm - closed.rel_disp_mm) * lay0.px_per_mm
    assert moved_px == pytest.approx(expected, abs=3.0)


def test_held_object_stays_with_the_fingers():
    closed, lifted = _grasp_and_lift("can", slip=False)
    assert abs(lifted.rel_disp_mm) < 0.5 and lifted.object_z_mm > 25.0
    lay = finger_layout(W, H, lifted.gripper_mm)
    moved_px = _bottom_row(_object_mask(lifted), lay) - _bottom_row(_object_mask(closed), lay)
    assert abs(moved_px) <= 2


def _table_edge_row(img: np.ndarray) -> int:
    """First row (from the top) whose outer columns are wood coloured (red well above blue)."""
    cols = np.r_[0:200, W - 200:W]
    redness = img[:, cols, 0].astype(float).mean(axis=1) - img[:, cols, 2].astype(float).mean(axis=1)
    return int(np.nonzero(redness > 40)[0][0])


def test_table_recedes_as_the_arm_lifts():
    closed, lifted = _grasp_and_lift("can", slip=False)
    a = render_eye_in_hand(_without_object(closed), W, H, np.random.default_rng(0))
    b = render_eye_in_hand(_without_object(lifted), W, H, np.random.default_rng(0))
    f = CAMERA.focal_px(W)
    depth_edge = CAMERA.table_far_x_mm - (closed.tcp_pose[0] - CAMERA.finger_plane_mm)
    expected = f * (lifted.pad_bottom_z_mm - closed.pad_bottom_z_mm) / depth_edge
    moved = _table_edge_row(b) - _table_edge_row(a)
    assert moved > 10 and moved == pytest.approx(expected, abs=2.0)
    # The near table (bottom rows) changes far more than the fingers (which do not move at all).
    lay = finger_layout(W, H, closed.gripper_mm)
    finger_col = int(lay.left_inner_u - (CAMERA.pad_thickness_mm + 6) * lay.px_per_mm)
    fingers = np.abs(a[:300, finger_col].astype(int) - b[:300, finger_col]).mean()
    table = np.abs(a[-150:].astype(int) - b[-150:]).mean()
    assert fingers < 6 < table


def test_frames_differ_by_noise_but_are_deterministic_for_a_seed():
    closed, _ = _grasp_and_lift("tennis_ball", slip=False)
    a1 = render_eye_in_hand(closed, W, H, np.random.default_rng(7))
    a2 = render_eye_in_hand(closed, W, H, np.random.default_rng(7))
    b = render_eye_in_hand(closed, W, H, np.random.default_rng(8))
    assert a1.shape == (H, W, 3) and a1.dtype == np.uint8
    assert np.array_equal(a1, a2)
    diff = np.abs(a1.astype(int) - b)
    assert 0.8 < diff.mean() < 6.0                       # noise, not a different picture
    assert np.percentile(diff, 99.9) < 40


def test_camera_scale_and_finger_layout():
    s = finger_plane_px_per_mm(W)
    assert s == pytest.approx((W / 2) / math.tan(math.radians(45)) / CAMERA.finger_plane_mm)
    lay = finger_layout(W, H, 60.0)
    assert lay.right_inner_u - lay.left_inner_u == pytest.approx(60.0 * s)
    assert lay.pad_bottom_v - lay.pad_top_v == pytest.approx(CAMERA.pad_height_mm * s)
    # The rendered pads sit where the layout says: silicone skin just outside each inner face.
    closed, _ = _grasp_and_lift("can", slip=False)
    lay = finger_layout(W, H, closed.gripper_mm)
    img = render_eye_in_hand(closed, W, H, np.random.default_rng(0))
    row = int((lay.pad_top_v + lay.pad_bottom_v) / 2)
    skin_l = img[row, int(lay.left_inner_u) - 3].astype(int)
    skin_r = img[row, int(lay.right_inner_u) + 2].astype(int)
    pcb = img[row, int(lay.left_inner_u - 3.5 * lay.px_per_mm)].astype(int)
    assert skin_l.min() > 170 and skin_r.min() > 170 and pcb.max() < 90


def test_sprites_follow_the_catalog_shape_and_texture():
    fill = {}
    for name in ("tennis_ball", "can", "tissue_box", "toy_duck"):
        obj = CATALOG[name]
        rgb, mask = build_sprite(obj, 4.0)
        assert mask.shape == (round(obj.height_mm * 4), round(obj.width_mm * 4))
        rgb2, mask2 = build_sprite(obj, 4.0)
        assert np.array_equal(rgb, rgb2) and np.array_equal(mask, mask2)      # deterministic per object
        inside = rgb[mask.astype(bool)].astype(float)
        assert inside.std(axis=0).max() > 12                                   # texture and shading
        fill[obj.category] = mask.mean()
    assert fill["sphere"] == pytest.approx(math.pi / 4, abs=0.03)
    assert fill["cylinder"] > 0.99 and fill["prism"] > 0.99
    assert fill["composite"] < 0.95
