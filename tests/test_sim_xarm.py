"""The simulated xArm on its own: state machine, cached report, return codes and shapes, the SDK's quirks, and
motion that takes simulated time through the world's plants."""
from __future__ import annotations

import math

import pytest

from mock.catalog import load_catalog
from mock.sim_xarm import SimXArmAPI
from mock.simclock import SimClock
from mock.world import World

CATALOG = load_catalog()


def make_world(speed=float("inf")):
    clock = SimClock(speed=speed)
    world = World(CATALOG["can"], clock)
    world.start()
    clock.start()
    world.place_object()
    return clock, world


@pytest.fixture
def sim():
    clock, world = make_world()
    api = SimXArmAPI(world, clock, do_not_open=True)
    yield clock, world, api
    clock.stop()


def ready(api):
    api.connect()
    assert api.clean_error() == 0
    assert api.motion_enable(True) == 0
    assert api.set_mode(0) == 0
    assert api.set_state(0) == 0


def test_state_machine_needs_enable_mode_and_state(sim, capsys):
    clock, world, api = sim
    api.connect()
    assert "ROBOT_IP: 127.0.0.1" in capsys.readouterr().out      # the SDK's stdout noise, copied
    assert api.get_state() == (0, 4)                               # motors off: stopped
    assert api.set_position(x=350, wait=False) == 9                # not ready to move
    api.motion_enable(True)
    assert api.get_state() == (0, 4)                               # still needs set_state(0)
    api.set_mode(0)
    api.set_state(0)
    assert api.get_state() == (0, 2)
    api.set_mode(0)                                                # configuration changed
    assert api.get_state() == (0, 5)
    assert api.set_position(x=350) == 9
    api.set_state(0)
    assert api.set_position(x=350, speed=100, mvacc=1000, wait=False) == 0
    assert api.get_state() == (0, 1)
    assert api.get_is_moving() is True
    assert api.set_state(4) == 0                                   # stop: holds where it is
    assert api.get_state() == (0, 4)
    assert world.arm.state(clock.now())[3] is False
    assert api.emergency_stop() is None


def test_motion_takes_simulated_time_and_wait_returns_after_the_end(sim):
    clock, world, api = sim
    ready(api)
    t0 = clock.now()
    code = api.set_position(x=400, y=0, z=200, roll=180, pitch=0, yaw=0, speed=100, mvacc=1000, wait=True,
                            timeout=20)
    elapsed = clock.now() - t0
    dist = math.dist((300, 0, 300), (400, 0, 200))
    expected = dist / 100 + 100 / 1000
    assert code == 0
    cmd = api.motion_commands[-1]
    assert cmd["t_end"] - cmd["t"] == pytest.approx(expected)         # trapezoid at 100 mm/s, 1000 mm/s^2
    assert elapsed >= expected and clock.now() >= cmd["t_end"]        # the wait outlasted the motion
    code, pose = api.get_position()
    assert code == 0 and pose[:3] == pytest.approx([400, 0, 200], abs=1e-6)
    assert isinstance(pose, list)


def test_wait_timeout_returns_100_and_keeps_moving(sim):
    clock, world, api = sim
    ready(api)
    code = api.set_position(z=250, speed=10, mvacc=100, wait=True, timeout=1.0)   # needs ~5.1 s
    assert code == 100
    assert api.get_state() == (0, 1)                               # the SDK does NOT stop the arm
    assert api.set_position(z=250, wait=True, timeout=10) == 0     # same target: finishes the move
    assert api.get_position()[1][2] == pytest.approx(250, abs=1e-6)


def test_speed_is_clamped_like_the_sdk_and_relative_moves_add(sim):
    clock, world, api = sim
    ready(api)
    api.set_position(x=310, speed=5000, mvacc=1e6, wait=True, timeout=5)
    assert api.motion_commands[-1]["speed"] == 1000 and api.motion_commands[-1]["acc"] == 50000
    api.set_position(z=-20, relative=True, speed=50, wait=True, timeout=5)
    assert api.get_position()[1][:3] == pytest.approx([310, 0, 280], abs=1e-6)
    assert api.set_position(x=310, wiat=True) == 0                # unknown kwargs are silently ignored


def test_cached_properties_lag_the_controller(sim):
    clock, world, api = sim
    ready(api)
    clock.stop()                                                   # freeze time: no report can arrive
    api.inject_controller_error(31)
    assert api.error_code == 0 and api.state == 2                  # stale cache
    assert api.get_err_warn_code() == (0, [31, 0])                 # fresh read ...
    assert api.error_code == 31                                    # ... refreshes the cache, as in the SDK
    api.clean_error()
    api.inject_controller_error(22)
    assert api.error_code == 0
    clock.start()
    clock.sleep(0.25)                                              # one report later
    assert api.error_code == 22 and api.state == 4


def test_controller_error_stops_the_arm_and_needs_a_full_re_enable(sim):
    clock, world, api = sim
    ready(api)
    api.set_position(z=200, speed=20, mvacc=200, wait=False)
    api.inject_controller_error(31, after_s=0.5)
    code = api.set_position(z=200, speed=20, mvacc=200, wait=True, timeout=20)
    assert code in (1, -9)                                         # error seen via the report or the state
    z = api.get_position()[1][2]
    assert 200 < z < 295                                           # stopped part-way
    clock.sleep(0.3)
    assert api.get_position()[1][2] == pytest.approx(z)           # and stays there
    assert api.set_position(z=250) == 1                            # refused while the error stands
    api.clean_error()
    assert api.get_state() == (0, 4)                               # clean_error does not re-enable
    assert api.set_position(z=250) == 9
    api.motion_enable(True)
    api.set_state(0)
    assert api.set_position(z=250, wait=True, timeout=10) == 0


def test_disconnected_calls_return_minus_one_and_connect_recovers(sim):
    clock, world, api = sim
    ready(api)
    api.inject_disconnect()
    assert api.connected is False
    assert api.get_position() == (-1, "xArm is not connect")
    assert api.get_gripper_position() == (-1, "xArm is not connect")
    assert api.set_position(x=320) == -1
    assert api.set_gripper_position(100) == -1
    api.connect()
    assert api.get_position()[0] == 0


def test_unreachable_and_hostname_fail_like_the_sdk(sim):
    clock, world, api = sim
    api.inject_unreachable()
    with pytest.raises(Exception, match="connect socket failed"):
        api.connect()
    api.inject_unreachable(False)
    api.connect()
    assert api.connected
    other = SimXArmAPI(world, clock, port="xarm.local", do_not_open=True)
    with pytest.raises(Exception, match="serial module is not found"):
        other.connect()


def test_gripper_units_speed_and_stall_on_the_object(sim):
    clock, world, api = sim
    ready(api)
    assert api.set_gripper_position(500, wait=True, wait_motion=False) == 0   # disabled G1: ignored
    assert api.get_gripper_position() == (0, 850)
    assert api.set_gripper_enable(True) == 0 and api.set_gripper_mode(0) == 0
    assert api.set_gripper_speed(1000) == 0
    t0 = clock.now()
    assert api.set_gripper_position(500, wait=True, wait_motion=False, timeout=10) == 0
    assert world.gripper.speed == pytest.approx(20.0)                         # 1000 * 0.02 mm/s
    assert clock.now() - t0 >= (86 - 50.588) / 20
    assert api.get_gripper_position() == (0, 500)
    # Move to the object and close fully: wait=True says 0 although the fingers stalled far from 0.
    api.set_position(*world.geometry.grasp_pose(), speed=200, mvacc=2000, wait=True, timeout=10)
    obj = world.obj
    stall_mm = obj.width_mm - world.f_max_n / obj.stiffness_n_per_mm
    assert api.set_gripper_position(0, wait=True, wait_motion=False, timeout=10) == 0
    code, pos = api.get_gripper_position()
    assert code == 0 and pos * 86 / 850 == pytest.approx(stall_mm, abs=0.06)
    assert api.get_gripper_status() == (0, 2)                                 # grasped
    assert world.snapshot().gripper_stalled


def test_gripper_waits_for_arm_motion_unless_told_not_to(sim):
    clock, world, api = sim
    ready(api)
    api.set_gripper_enable(True)
    polls = []
    real_get_state = api.get_state
    api.get_state = lambda: (polls.append(clock.now()), real_get_state())[1]
    t0 = clock.now()
    api.set_gripper_position(850)                      # idle arm: the SDK's wait_move still costs ~0.5 s
    assert clock.now() - t0 >= 0.45 and len(polls) >= 10
    polls.clear()
    api.set_gripper_position(850, wait_motion=False)
    assert polls == []                                 # no arm wait at all
    api.set_position(z=280, speed=20, mvacc=200, wait=False)   # ~1.1 s of motion
    api.set_gripper_position(800)
    assert not world.arm.state(clock.now())[3]         # it returned only after the arm stopped
    assert api.get_position()[1][2] == pytest.approx(280)


def test_gripper_fault_quirks(sim):
    clock, world, api = sim
    ready(api)
    api.set_gripper_enable(True)
    api.inject_gripper_error(23)
    ret = api.get_gripper_position()
    assert ret == 102 and not isinstance(ret, tuple)   # a bare int
    assert api.get_gripper_err_code() == (0, 23)
    assert api.set_gripper_position(100, wait_motion=False) == 102
    assert api.set_gripper_enable(True) == 102
    assert api.clean_gripper_error() == 0
    assert api.get_gripper_position() == (0, 850)
    api.set_gripper_position(300, wait=True, wait_motion=False, timeout=1)
    assert api.get_gripper_position() == (0, 850)      # cleaned but still disabled
    api.inject_controller_error(28)                    # end-module link down
    assert api.get_gripper_position() == (1, None)
    assert api.set_gripper_enable(True) == 1
