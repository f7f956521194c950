"""The contact model against the critical-width rule, and the world's truth bookkeeping."""
import math
from dataclasses import replace

import pytest

from mock.catalog import G, load_catalog
from mock.simclock import SimClock
from mock.world import World

CATALOG = load_catalog()


def run_grasp(spec, opening_mm, lift_mm=30.0, f_max=40.0):
    clock = SimClock(speed=math.inf)
    world = World(spec, clock, f_max_n=f_max)
    world.start()
    clock.start()
    try:
        world.place_object()
        pose = world.geometry.grasp_pose()
        world.gripper.command(min(spec.width_mm + 8, 86.0), 100.0)
        clock.wait_until(world.arm.move_linear(pose, 200, 2000) + 0.01)
        world.gripper.command(opening_mm, 40.0)
        clock.sleep(2.0)
        squeezed = world.snapshot()
        top = list(pose)
        top[2] += lift_mm
        clock.wait_until(world.arm.move_linear(top, 20, 200) + 0.05)
        return squeezed, world.snapshot(), world.truth(series=True)
    finally:
        clock.stop()


@pytest.mark.parametrize("name", ["tennis_ball", "water_bottle", "sponge", "soap_bar", "stapler"])
def test_lifts_iff_below_critical_opening(name):
    spec = replace(CATALOG[name], friction_jitter=0.0, height_mm=200.0)
    pc = spec.critical_opening_mm()
    assert pc == pytest.approx(spec.width_mm - spec.mass_g / 1000 * G / (2 * spec.friction * spec.stiffness_n_per_mm))
    _, _, held = run_grasp(spec, pc - 0.3)
    _, _, slipped = run_grasp(spec, pc + 0.3)
    assert not held["slipped"] and held["object_lift_mm"] > 29.0
    assert slipped["slipped"] and slipped["object_lift_mm"] < 1.0
    assert slipped["rel_disp_at_top_mm"] > 25.0
    assert slipped["slip_onset_t"] is not None and held["slip_onset_t"] is None


def test_normal_force_follows_squeeze_and_stalls_at_force_limit():
    spec = replace(CATALOG["water_bottle"], friction_jitter=0.0, height_mm=200.0)
    k, w = spec.stiffness_n_per_mm, spec.width_mm
    squeezed, _, _ = run_grasp(spec, w - 3.0, lift_mm=1.0)
    assert squeezed.normal_n == pytest.approx(k * 3.0, rel=1e-6)
    assert squeezed.gripper_mm == pytest.approx(w - 3.0, abs=1e-6)
    f_max = 5.0
    stalled, _, _ = run_grasp(spec, 0.0, lift_mm=1.0, f_max=f_max)
    assert stalled.normal_n == pytest.approx(f_max)
    assert stalled.gripper_mm == pytest.approx(w - f_max / k, abs=1e-6)
    assert stalled.gripper_stalled


def test_no_contact_when_opening_wider_than_object():
    spec = replace(CATALOG["can"], friction_jitter=0.0)
    squeezed, top, truth = run_grasp(spec, spec.width_mm + 2.0)
    assert squeezed.normal_n == 0.0 and not squeezed.in_contact
    assert top.object_z_mm == 0.0
    assert truth["contact_t"] is None


def test_friction_jitter_draws_a_new_friction_per_grasp():
    spec = CATALOG["can"]
    clock = SimClock(speed=math.inf)
    world = World(replace(spec, friction_jitter=0.05), clock, seed=3)
    draws = []
    for _ in range(50):
        world.place_object()
        draws.append(world.truth(series=False)["friction"])
    rel = [d / spec.friction - 1 for d in draws]
    assert len(set(draws)) == 50
    assert 0.02 < (sum(r * r for r in rel) / len(rel)) ** 0.5 < 0.08
    world_b = World(replace(spec, friction_jitter=0.05), SimClock(speed=math.inf), seed=3)
    world_b.place_object()
    assert world_b.truth(series=False)["friction"] == draws[0]


def test_a_grasp_that_never_touches_the_object_is_a_slip():
    spec = replace(CATALOG["can"], friction_jitter=0.0, height_mm=200.0)
    _, _, truth = run_grasp(spec, spec.width_mm + 2.0)
    assert truth["slipped"] and truth["object_lift_mm"] == 0.0
    assert truth["rel_disp_at_top_mm"] == pytest.approx(30.0, abs=0.01)
    assert truth["slip_onset_t"] is not None and truth["slip_onset_t"] == truth["lift_start_t"]
