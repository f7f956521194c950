"""The xArm driver as the application makes it (rig.build.arm_kwargs): an [arm] section, a [gripper] section and
the [safety] box, for the tests that drive it directly on a loopback address."""
from __future__ import annotations

import dataclasses

from drivers.settings import ArmSettings, GripperSettings
from drivers.xarm import XArmDriver, open_xarm
from protocols.settings import SafetySettings

_ARM_KEYS = {f.name for f in dataclasses.fields(ArmSettings)}
SAFETY = SafetySettings()


def _split(ip: str, gripper: GripperSettings | None, options: dict) -> tuple[tuple, dict]:
    """[arm] keys of `options` go into the section, the rest to the driver."""
    arm = ArmSettings(ip=ip, **{k: v for k, v in options.items() if k in _ARM_KEYS})
    rest = {k: v for k, v in options.items() if k not in _ARM_KEYS}
    box = {"workspace_min": tuple(SAFETY.workspace_min), "workspace_max": tuple(SAFETY.workspace_max)}
    return (arm, gripper), {**box, **rest}


def make_arm(ip: str = "127.0.0.1", *, gripper: GripperSettings | None = None, **options) -> XArmDriver:
    """XArmDriver at `ip`: [arm] keys (command_timeout_s=...) and driver arguments (api=, clock=, ...) mixed."""
    args, kwargs = _split(ip, gripper, options)
    return XArmDriver(*args, **kwargs)


def connect_arm(ip: str, **options) -> XArmDriver:
    """open_xarm with the same arguments as make_arm."""
    args, kwargs = _split(ip, None, options)
    return open_xarm(*args, **kwargs)
