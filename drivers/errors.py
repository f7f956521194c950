"""Typed device errors. Each message names the device, what went wrong, and what to do about it, so that the
application can print it as one line."""
from __future__ import annotations


class DeviceError(RuntimeError):
    """Base of every device failure; `str(err)` is a one-line, user-facing message."""


class ArmError(DeviceError):
    """The arm or its gripper refused, failed or faulted. `code` is the SDK return code or controller error."""

    def __init__(self, message: str, code: int | None = None, controller_error: int | None = None):
        super().__init__(message)
        self.code = code
        self.controller_error = controller_error


class ArmTimeout(ArmError):
    """A bounded wait ran out; the arm has been stopped."""


class ArmCommTimeout(ArmError):
    """The controller did not answer a command or query within its bound (silent, unplugged or too slow)."""


class ArmStopUnconfirmed(ArmError):
    """stop() could not confirm that the arm stopped: it may still be moving (use the emergency stop)."""


class CameraError(DeviceError):
    pass


class TactileError(DeviceError):
    pass


class NoDevice(DeviceError):
    """A device that the config names is not there (unplugged, wrong address)."""
