"""SimXArmAPI must look exactly like the installed xarm.wrapper.XArmAPI wherever our driver can see it: every
public method the simulator defines (fault injection aside) exists in the SDK with the same parameter names,
kinds, order and defaults, and every property it defines is a property there too."""
from __future__ import annotations

import inspect

import pytest

from drivers.xarm import load_sdk
from mock.sim_xarm import SIM_ONLY_METHODS, SimXArmAPI

XArmAPI, SDK_VERSION = load_sdk()          # quiet import (the SDK prints SDK_VERSION on import)


def _public_members():
    return sorted((name, member) for name, member in vars(SimXArmAPI).items()
                  if not name.startswith("_") and name not in SIM_ONLY_METHODS
                  and (inspect.isfunction(member) or isinstance(member, property)))


def _params(fn, drop=()):
    return [(p.name, p.kind, p.default) for p in inspect.signature(fn).parameters.values() if p.name not in drop]


def test_sdk_version_is_the_pinned_one():
    assert SDK_VERSION == "1.18.4"


def test_the_simulator_covers_what_the_driver_calls():
    names = {name for name, _ in _public_members()}
    needed = {"connect", "disconnect", "set_timeout", "get_state", "set_state", "set_mode", "motion_enable",
              "clean_error", "clean_warn", "get_err_warn_code", "get_position", "set_position", "get_is_moving",
              "emergency_stop", "set_gripper_enable", "set_gripper_mode", "set_gripper_speed",
              "set_gripper_position", "get_gripper_position", "get_gripper_err_code", "clean_gripper_error",
              "get_gripper_status", "get_gripper_version", "connected", "state", "error_code", "version",
              "version_number", "sn", "axis"}
    assert needed <= names, f"missing: {sorted(needed - names)}"


@pytest.mark.parametrize("name,member", _public_members(), ids=lambda v: v if isinstance(v, str) else "")
def test_public_member_matches_the_sdk(name, member):
    sdk_member = inspect.getattr_static(XArmAPI, name, None)
    assert sdk_member is not None, f"XArmAPI has no {name!r}: the simulator invents API"
    if isinstance(member, property):
        assert isinstance(sdk_member, property), f"XArmAPI.{name} is not a property"
        return
    assert inspect.isfunction(sdk_member), f"XArmAPI.{name} is not a method"
    assert _params(member) == _params(sdk_member), (
        f"{name}: simulator {inspect.signature(member)} != SDK {inspect.signature(sdk_member)}")


def test_constructor_matches_after_world_and_clock():
    sim = _params(SimXArmAPI.__init__, drop=("world", "clock"))
    sdk = _params(XArmAPI.__init__)
    # The simulator's default port is the loopback controller; the SDK has no default (None).
    assert [(n, k) for n, k, _ in sim] == [(n, k) for n, k, _ in sdk]
    assert [d for n, _, d in sim if n != "port"] == [d for n, _, d in sdk if n != "port"]
