"""The xArm 7 + xArm Gripper (G1) driver over `xarm-python-sdk` (drivers.types.ArmGripper).

The SDK reports failures as return codes, prints to stdout, changes the process-wide socket timeout, waits
forever when asked to wait without a timeout, and has gripper calls that lie (a bare int instead of a tuple,
"done" when the fingers stall). This driver is the one place that knows all that (REFERENCE.md section 1):

* the SDK is imported lazily and quietly: its stdout prints and its stdout log handlers are captured and
  forwarded to the `drivers.xarm.sdk` logger; `socket.setdefaulttimeout` is restored after connect();
* every non-zero return code becomes an ArmError subclass that names the code and its meaning; controller
  errors are read fresh with get_err_warn_code() (the `error_code` property is up to 200 ms stale);
* every motion wait is bounded by a timeout computed from distance, speed and acceleration plus a margin;
  when it runs out the arm is stopped and ArmTimeout raised (the SDK itself keeps moving on code 100);
* speeds and accelerations are clamped to the configured maximum; targets outside the safety box are
  refused before anything is sent; gripper openings outside [0, max_opening_mm] are refused;
* the gripper is commanded without the SDK's arm-motion wait (wait_motion=False) and without its wait
  (which returns 0 on a stall): set_gripper_mm polls the position on our clock until the fingers stop.

All timeouts and `t_host` run on the clock passed in (the simulated rig passes its simulated clock together
with mock.sim_xarm.SimXArmAPI as `api`).

Stop and re-enable: stop() sets state 4 (the arm halts where it is, motors stay on). The next motion command
re-arms it with set_state(0) on its own when the stop was ours; after a controller error (collision, e-stop)
motion stays refused until enable() (clean_error, clean_warn, motion_enable, set_mode(0), set_state(0)).
The gripper is not touched by stop(): it keeps its grip.
"""
from __future__ import annotations

import contextlib
import io
import logging
import math
import re
import socket
import threading
from typing import Any, Callable, Sequence

from drivers.clock import HOST_CLOCK
from drivers.errors import ArmError, ArmTimeout, NoDevice
from drivers.gripper_table import GripperRangeError, GripperTable
from drivers.types import ArmState, Clock, DeviceInfo

log = logging.getLogger(__name__)
sdk_log = logging.getLogger(__name__ + ".sdk")

Pose = tuple[float, float, float, float, float, float]

# ----------------------------------------------------------------------------------------- error types


class ArmNotConnected(ArmError):
    """The command socket is closed (code -1): call reconnect()."""


class ArmNotReady(ArmError):
    """The controller refuses motion (state 4/5, motors off; codes 9, -2, -9): run enable()."""


class ArmLimitError(ArmError):
    """A target outside the safety workspace, the joint limits or the SDK's ranges (refused, nothing moved)."""


class ArmControllerError(ArmError):
    """The controller reports an error code (C<n>); the arm has stopped."""


class ArmCollision(ArmControllerError):
    """Controller error 31: a collision caused abnormal current."""


class ArmEmergencyStop(ArmControllerError):
    """Controller errors 1-3: an emergency stop button or input is active."""


class GripperError(ArmError):
    """The gripper reports a fault (code 102 and a gripper error code), or refused an opening."""


class GripperCommError(GripperError, ArmControllerError):
    """Controller errors 19/28: the end-module (tool RS485) link to the gripper failed."""


class ArmInterrupted(ArmError):
    """A waited motion ended early because stop() was called (from another thread, e.g. a slip reflex)."""


class ArmConfigError(ArmError):
    """An option the SDK would misread (for example a hostname instead of an IPv4 address)."""


API_CODES: dict[int, str] = {
    -1: "not connected",
    -2: "not ready (motors off or state not set)",
    -3: "SDK exception (bad parameter?)",
    -4: "command does not exist",
    -6: "Cartesian limit",
    -7: "joint limit",
    -8: "out of range",
    -9: "arm stopped (emergency stop or state 4)",
    1: "the controller has an error",
    2: "the controller has a warning",
    3: "controller reply timeout",
    4: "TCP reply length error",
    5: "TCP reply sequence error",
    6: "TCP protocol flag error",
    7: "TCP reply does not match the command",
    8: "socket send error",
    9: "not ready to move",
    10: "invalid result or execution failed",
    11: "other error",
    12: "parameter error",
    51: "mode not correct",
    100: "wait timeout",
    101: "state check failed too often",
    102: "end effector (gripper) fault",
    103: "end effector not enabled",
}

CONTROLLER_ERRORS: dict[int, str] = {
    1: "emergency stop button on the controller pressed",
    2: "emergency IO of the control box triggered",
    3: "emergency stop of the three-state switch pressed",
    10: "servo motor error", 11: "servo motor 1 error", 12: "servo motor 2 error", 13: "servo motor 3 error",
    14: "servo motor 4 error", 15: "servo motor 5 error", 16: "servo motor 6 error", 17: "servo motor 7 error",
    18: "force-torque sensor communication error",
    19: "end effector communication error",
    21: "kinematic error (target not reachable)",
    22: "self-collision",
    23: "joint angle exceeds limit",
    24: "speed exceeds limit",
    25: "planning error",
    26: "Linux RT error",
    27: "command reply error",
    28: "end module communication error",
    30: "feedback speed exceeds limit",
    31: "collision caused abnormal current",
    35: "safety boundary limit",
    38: "abnormal joint angle",
}

GRIPPER_ERRORS: dict[int, str] = {
    9: "current detection error", 11: "current overlimit", 12: "speed overlimit",
    14: "position command overlimit", 15: "EEPROM read/write error", 20: "driver IC hardware error",
    21: "driver IC initialisation error", 23: "large motor position deviation",
    25: "command over software limit", 26: "feedback position over software limit",
    33: "drive overloaded", 34: "motor overload", 36: "driver type error",
}

_IPV4 = re.compile(r"^(?:(?:25[0-5]|2[0-4][0-9]|[01]?[0-9][0-9]?)\.){3}(?:25[0-5]|2[0-4][0-9]|[01]?[0-9][0-9]?)$")


def code_meaning(code: int) -> str:
    return API_CODES.get(code, "unknown code")


def controller_error_meaning(err: int) -> str:
    return CONTROLLER_ERRORS.get(err, "see the xArm controller error table")


def is_ipv4(address: str) -> bool:
    return address == "localhost" or bool(_IPV4.match(address))


# ---------------------------------------------------------------------------------------- quiet SDK access

_sdk_lock = threading.Lock()
_sdk: dict[str, Any] = {}


class _ForwardToLogging(logging.Handler):
    """Replaces the SDK's stdout log handlers: its records go to our `drivers.xarm.sdk` logger instead."""

    def emit(self, record: logging.LogRecord) -> None:
        sdk_log.log(record.levelno, "%s", record.getMessage())


@contextlib.contextmanager
def _quiet_stdout():
    """Capture what the SDK prints (a process-wide redirect, kept as short as one call) and log it."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    finally:
        for line in buf.getvalue().splitlines():
            if line.strip():
                sdk_log.info("%s", line.strip())


def load_sdk() -> tuple[type, str]:
    """Import xarm-python-sdk once, quietly: returns (XArmAPI class, SDK version)."""
    with _sdk_lock:
        if not _sdk:
            try:
                with _quiet_stdout():
                    from xarm.version import __version__
                    from xarm.wrapper import XArmAPI
                    from xarm.core.utils import log as sdk_logmod
            except ImportError as exc:
                raise NoDevice(f"xarm-python-sdk is not installed ({exc}): run `make test` or "
                               f"`pip install xarm-python-sdk==1.18.4`") from None
            forward = _ForwardToLogging()
            for lg in (getattr(sdk_logmod, "logger", None), getattr(sdk_logmod, "origin_logger", None)):
                if isinstance(lg, logging.Logger):
                    for h in list(lg.handlers):
                        if isinstance(h, logging.StreamHandler):
                            lg.removeHandler(h)
                    lg.addHandler(forward)
                    lg.propagate = False
            _sdk.update(XArmAPI=XArmAPI, version=__version__)
        return _sdk["XArmAPI"], _sdk["version"]


def sdk_version() -> str:
    try:
        return load_sdk()[1]
    except NoDevice:
        return "not installed"


# ---------------------------------------------------------------------------------------------- helpers


def _split(ret: Any) -> tuple[int, Any]:
    """(code, value) from an SDK reply that may be a tuple, a bare int (the gripper quirk) or None."""
    if ret is None:
        return 0, None
    if isinstance(ret, (tuple, list)):
        return int(ret[0]), (ret[1] if len(ret) > 1 else None)
    return int(ret), None


def trapezoid_duration(distance: float, speed: float, acc: float) -> float:
    """Time for a rest-to-rest move of `distance` with peak speed `speed` and acceleration `acc`."""
    if distance <= 0:
        return 0.0
    if distance >= speed * speed / acc:
        return distance / speed + speed / acc
    return 2.0 * math.sqrt(distance / acc)


class XArmDriver:
    """drivers.types.ArmGripper over xarm.wrapper.XArmAPI (or an object with the same methods, `api`)."""

    def __init__(self, ip: str = "192.168.1.208", *, report_type: str = "rich", check_joint_limit: bool = True,
                 forbid_uds: bool = True, baud_checkset: bool = False, connect_timeout_s: float = 5.0,
                 command_timeout_s: float = 3.0, max_speed_mm_s: float = 250.0, max_acc_mm_s2: float = 2000.0,
                 workspace_min: Sequence[float] = (150.0, -300.0, 60.0),
                 workspace_max: Sequence[float] = (650.0, 300.0, 500.0),
                 gripper_table: GripperTable | None = None, gripper_speed: int = 1500,
                 gripper_timeout_s: float = 5.0, max_opening_mm: float = 77.0, motion_margin_s: float = 2.0,
                 gripper_poll_s: float = 0.05, gripper_settle_s: float = 0.3,
                 gripper_start_grace_s: float = 0.5, api: Any = None,
                 clock: Clock | None = None):
        ip = str(ip)
        if not is_ipv4(ip):
            raise ArmConfigError(f"[arm] ip {ip!r} is not a dotted IPv4 address (or 'localhost'): the xArm SDK "
                                 f"opens anything else as a serial port; give an address such as 192.168.1.208")
        if report_type not in ("rich", "real"):
            raise ArmConfigError(f"[arm] report_type {report_type!r} must be 'rich' or 'real'")
        if len(workspace_min) != 3 or len(workspace_max) != 3 or \
                any(a >= b for a, b in zip(workspace_min, workspace_max)):
            raise ArmConfigError("[safety] workspace_min must be below workspace_max on x, y and z")
        if not (max_speed_mm_s > 0 and max_acc_mm_s2 > 0):
            raise ArmConfigError("[arm] max_speed_mm_s and max_acc_mm_s2 must be > 0")
        self.ip = ip
        self.report_type = report_type
        self.check_joint_limit = check_joint_limit
        self.forbid_uds = forbid_uds
        self.baud_checkset = baud_checkset
        self.connect_timeout_s = float(connect_timeout_s)
        self.command_timeout_s = float(command_timeout_s)
        self.max_speed_mm_s = float(max_speed_mm_s)
        self.max_acc_mm_s2 = float(max_acc_mm_s2)
        self.workspace_min = tuple(float(v) for v in workspace_min)
        self.workspace_max = tuple(float(v) for v in workspace_max)
        self.table = gripper_table or GripperTable([0, 850], [0.0, 86.0])
        self.gripper_speed = int(min(max(int(gripper_speed), 1), 5000))
        self.gripper_timeout_s = float(gripper_timeout_s)
        self.max_opening_mm = min(float(max_opening_mm), self.table.mm_range[1])
        self.motion_margin_s = float(motion_margin_s)
        self.gripper_poll_s = float(gripper_poll_s)
        self.gripper_settle_s = float(gripper_settle_s)
        self.gripper_start_grace_s = float(gripper_start_grace_s)
        self.clock: Clock = clock or HOST_CLOCK
        self._api = api
        self._stopped_by_us = False
        self._motion_deadline: float | None = None
        self._motion_started_t: float | None = None
        self._lock = threading.RLock()

    # ------------------------------------------------------------------------------------ connection
    @property
    def api(self) -> Any:
        """The SDK object (XArmAPI or the simulator); None before connect()."""
        return self._api

    @property
    def connected(self) -> bool:
        return self._api is not None and bool(self._api.connected)

    def _build_api(self) -> Any:
        XArmAPI, _ = load_sdk()
        with _quiet_stdout():
            return XArmAPI(self.ip, is_radian=False, do_not_open=True, report_type=self.report_type,
                           check_joint_limit=self.check_joint_limit, forbid_uds=self.forbid_uds,
                           baud_checkset=self.baud_checkset)

    def connect(self) -> None:
        """Open the command and report sockets; NoDevice within connect_timeout_s when nothing answers."""
        with self._lock:
            if self._api is None:
                self._api = self._build_api()
            if self._api.connected:
                return
            api = self._api
            outcome: dict[str, Any] = {}
            cancelled = threading.Event()
            old_timeout = socket.getdefaulttimeout()

            def attempt() -> None:
                try:
                    api.connect()
                    outcome["ok"] = True
                except Exception as exc:            # the SDK raises bare Exception('connect socket failed')
                    outcome["error"] = exc
                finally:
                    socket.setdefaulttimeout(old_timeout)
                    if cancelled.is_set() and outcome.get("ok"):
                        with contextlib.suppress(Exception):
                            api.disconnect()

            worker = threading.Thread(target=attempt, name="xarm-connect", daemon=True)
            try:
                with _quiet_stdout():
                    worker.start()
                    worker.join(self.connect_timeout_s)
            finally:
                socket.setdefaulttimeout(old_timeout)
            if worker.is_alive() or not outcome.get("ok") or not api.connected:
                cancelled.set()
                with contextlib.suppress(Exception):
                    api.disconnect()
                why = "no answer" if worker.is_alive() else str(outcome.get("error") or "not connected")
                raise NoDevice(f"xArm at {self.ip} unreachable ({why}): check the cable and [arm] ip in the "
                               f"config")
            with contextlib.suppress(Exception):
                api.set_timeout(self.command_timeout_s)
            self._stopped_by_us = False
            log.info("connected to xArm at %s (%s)", self.ip, getattr(api, "version", "?"))

    def reconnect(self) -> None:
        """Drop the sockets and connect again (the SDK never reconnects the command socket by itself).
        The controller keeps its state: call enable() afterwards if it reported an error."""
        with self._lock:
            if self._api is not None:
                with contextlib.suppress(Exception):
                    self._api.disconnect()
            self.connect()

    def close(self) -> None:
        """Stop any motion and disconnect. Safe to call twice."""
        with self._lock:
            api = self._api
            if api is None:
                return
            if api.connected:
                with contextlib.suppress(Exception):
                    if api.get_is_moving():
                        api.set_state(4)
                with contextlib.suppress(Exception):
                    api.disconnect()

    # ---------------------------------------------------------------------------------------- errors
    def _require_api(self) -> Any:
        if self._api is None:
            raise ArmNotConnected(f"xArm at {self.ip} is not connected: call connect() first", code=-1)
        return self._api

    def _fresh_errors(self) -> tuple[int, int]:
        """(controller error, warning) read from the controller now; (0, 0) when unreadable."""
        try:
            code, value = _split(self._api.get_err_warn_code())
        except Exception:
            return 0, 0
        if code == 0 and isinstance(value, (list, tuple)) and len(value) >= 2:
            return int(value[0]), int(value[1])
        return 0, 0

    def _controller_exception(self, err: int, what: str, code: int | None = None) -> ArmError:
        meaning = controller_error_meaning(err)
        if err == 31:
            return ArmCollision(f"xArm collision (controller error C31: {meaning}) during {what}: the arm "
                                f"stopped; clear the obstacle, then run enable()", code=code, controller_error=err)
        if err in (19, 28):
            return GripperCommError(f"xArm gripper link failed (controller error C{err}: {meaning}) during "
                                    f"{what}: check the gripper cable and [arm] baud_checkset, then run enable()",
                                    code=code, controller_error=err)
        if err in (1, 2, 3):
            return ArmEmergencyStop(f"xArm emergency stop (controller error C{err}: {meaning}) during {what}: "
                                    f"release it, then run enable()", code=code, controller_error=err)
        return ArmControllerError(f"xArm controller error C{err} ({meaning}) during {what}: the arm stopped; "
                                  f"fix the cause, then run enable()", code=code, controller_error=err)

    def _gripper_exception(self, what: str, code: int | None = 102) -> ArmError:
        gcode, gerr = -1, 0
        with contextlib.suppress(Exception):
            gcode, gerr = _split(self._api.get_gripper_err_code())
        err, _ = self._fresh_errors()
        if err:
            return self._controller_exception(err, what, code)
        detail = f"gripper error G{gerr}: {GRIPPER_ERRORS.get(int(gerr or 0), 'unknown')}" if gcode == 0 and gerr \
            else "gripper error code unreadable"
        return GripperError(f"xArm gripper fault during {what} (code {code}: {code_meaning(code or 102)}; "
                            f"{detail}): run enable() to clean and re-enable it", code=code)

    def _raise_for(self, code: int, what: str) -> None:
        """Turn a non-zero SDK code into the matching ArmError (controller errors are read fresh)."""
        if code == 0:
            return
        if code == -1 or not self._api.connected:
            raise ArmNotConnected(f"xArm {what} failed: not connected (code -1): check the cable, then call "
                                  f"reconnect()", code=-1)
        if code == 102 or code == 103:
            raise self._gripper_exception(what, code)
        err, _ = self._fresh_errors()
        if err:
            raise self._controller_exception(err, what, code)
        if code == 100:
            raise ArmTimeout(f"xArm {what} timed out (code 100): the arm has been stopped", code=code)
        if code in (9, -2, -9):
            raise ArmNotReady(f"xArm {what} refused (code {code}: {code_meaning(code)}): run enable()", code=code)
        if code in (-6, -7, -8):
            raise ArmLimitError(f"xArm {what} refused (code {code}: {code_meaning(code)}): choose a target "
                                f"within the arm's limits", code=code)
        raise ArmError(f"xArm {what} failed (code {code}: {code_meaning(code)})", code=code)

    def _call(self, what: str, fn: Callable, *args, **kwargs) -> Any:
        """Call one SDK method; raise on a non-zero code; return the value part of the reply."""
        self._require_api()
        code, value = _split(fn(*args, **kwargs))
        self._raise_for(code, what)
        return value

    # ----------------------------------------------------------------------------------------- enable
    def _get_state(self) -> int:
        return int(self._call("get_state", self._api.get_state))

    def enable(self) -> None:
        """Clear errors and warnings, enable the motors, position mode, ready state; enable the gripper."""
        api = self._require_api()
        with self._lock:
            self._call("clean_error", api.clean_error)
            self._call("clean_warn", api.clean_warn)
            gcode, gerr = _split(api.get_gripper_err_code())
            if gcode == 0 and gerr:
                self._call("clean_gripper_error", api.clean_gripper_error)
            self._call("motion_enable", api.motion_enable, True)
            self._call("set_mode(0)", api.set_mode, 0)
            self._call("set_state(0)", api.set_state, 0)
            deadline = self.clock.now() + self.command_timeout_s
            while self._get_state() not in (1, 2):
                if self.clock.now() >= deadline:
                    err, _ = self._fresh_errors()
                    if err:
                        raise self._controller_exception(err, "enable")
                    raise ArmNotReady(f"xArm did not become ready after enable (state {self._get_state()}): "
                                      f"check the emergency stop and the controller", code=9)
                self.clock.sleep(0.05)
            self._stopped_by_us = False
            self._call("set_gripper_mode(0)", api.set_gripper_mode, 0)
            self._call("set_gripper_enable", api.set_gripper_enable, True)
            self._call("set_gripper_speed", api.set_gripper_speed, self.gripper_speed)
            self.check_fault()

    def _ensure_ready(self, what: str) -> None:
        """Before motion: re-arm after our own stop(); refuse (with the reason) when the controller is down."""
        state = self._get_state()
        if state in (1, 2):
            return
        err, _ = self._fresh_errors()
        if err:
            raise self._controller_exception(err, what)
        if state == 5 or (state == 4 and self._stopped_by_us) or state == 3:
            self._call("set_state(0)", self._api.set_state, 0)
            if self._get_state() in (1, 2):
                self._stopped_by_us = False
                return
        raise ArmNotReady(f"xArm not ready for {what} (state {state}): run enable()", code=9)

    # ----------------------------------------------------------------------------------------- motion
    def _check_pose(self, pose: Sequence[float], what: str) -> Pose:
        if len(pose) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pose):
            raise ArmLimitError(f"xArm {what}: a pose is 6 finite numbers (x, y, z mm; roll, pitch, yaw deg), "
                                f"got {pose!r}")
        for axis, v, lo, hi in zip("xyz", pose[:3], self.workspace_min, self.workspace_max):
            if not lo <= v <= hi:
                raise ArmLimitError(f"xArm {what} refused: {axis} = {v:.1f} mm lies outside the safety workspace "
                                    f"[{lo:g}, {hi:g}] ([safety] workspace_min/max); nothing was sent")
        return tuple(float(v) for v in pose)  # type: ignore[return-value]

    def _clamp(self, speed: float, acc: float) -> tuple[float, float]:
        if not (speed > 0 and acc > 0):
            raise ArmLimitError(f"xArm motion needs speed > 0 and acceleration > 0 (got {speed}, {acc})")
        s, a = min(float(speed), self.max_speed_mm_s), min(float(acc), self.max_acc_mm_s2)
        if s < speed or a < acc:
            log.info("xArm speed %.0f mm/s, acc %.0f mm/s^2 clamped to %.0f, %.0f", speed, acc, s, a)
        return s, a

    def expected_duration(self, start: Sequence[float], target: Sequence[float], speed: float,
                          acc: float) -> float:
        """Duration of a linear move (translation, or the largest angle change in degrees if it is larger)."""
        dist = math.dist(start[:3], target[:3])
        rot = max(abs(a - b) for a, b in zip(start[3:], target[3:]))
        return trapezoid_duration(max(dist, rot), speed, acc)

    def _timeout_for(self, duration: float, timeout_s: float | None) -> float:
        if timeout_s is not None:
            if not timeout_s > 0:
                raise ArmLimitError(f"xArm motion timeout must be > 0 (got {timeout_s})")
            return float(timeout_s)
        return duration * 1.25 + self.motion_margin_s

    def _move(self, target: Pose, speed: float, acc: float, timeout_s: float | None, wait: bool,
              what: str) -> None:
        api = self._require_api()
        speed, acc = self._clamp(speed, acc)
        # The lock covers the checks and the command, never the wait: stop() must get through at any time.
        with self._lock:
            self._ensure_ready(what)
            start = self.pose()
            timeout = self._timeout_for(self.expected_duration(start, target, speed, acc), timeout_s)
            x, y, z, roll, pitch, yaw = target
            self._motion_started_t = self.clock.now()
            self._stopped_by_us = False
            if not wait:
                code, _ = _split(api.set_position(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, speed=speed,
                                                  mvacc=acc, relative=False, is_radian=False, wait=False))
                if code != 0:
                    self._after_motion_failure(code, what)
                self._motion_deadline = self._motion_started_t + timeout
                return
        # wait=True always with an explicit timeout (the SDK waits forever on None and keeps moving on 100).
        code, _ = _split(api.set_position(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, speed=speed,
                                          mvacc=acc, relative=False, is_radian=False, wait=True,
                                          timeout=timeout))
        if code == 100:
            self.stop()
            raise ArmTimeout(f"xArm {what} did not finish within {timeout:.1f} s (code 100): the arm has "
                             f"been stopped", code=100)
        if code != 0:
            self._after_motion_failure(code, what)

    def _after_motion_failure(self, code: int, what: str) -> None:
        err, _ = self._fresh_errors()
        if err:
            raise self._controller_exception(err, what, code)
        if code == -9 and self._stopped_by_us:
            raise ArmInterrupted(f"xArm {what} interrupted: stop() was called", code=code)
        self._raise_for(code, what)

    def move_to(self, pose: Sequence[float], speed_mm_s: float, acc_mm_s2: float,
                timeout_s: float | None = None) -> None:
        """Linear move to a Cartesian pose; blocks until it ends (bounded by `timeout_s` or the computed
        duration plus margin). Raises ArmLimitError before sending anything if the target is outside the box."""
        target = self._check_pose(pose, "move_to")
        self._move(target, speed_mm_s, acc_mm_s2, timeout_s, wait=True, what="move_to")

    def move_z(self, dz_mm: float, speed_mm_s: float, acc_mm_s2: float, timeout_s: float | None = None,
               wait: bool = True) -> None:
        """Relative move along the base z axis. With wait=False it returns once the motion started: poll
        read_state()/wait_motion() and call stop() to end it early (the slip reflex)."""
        if not math.isfinite(dz_mm):
            raise ArmLimitError(f"xArm move_z: dz must be a finite number (got {dz_mm})")
        here = self.pose()
        target = self._check_pose((here[0], here[1], here[2] + float(dz_mm), *here[3:]), "move_z")
        self._move(target, speed_mm_s, acc_mm_s2, timeout_s, wait=wait, what=f"move_z({dz_mm:+.1f} mm)")

    def wait_motion(self, timeout_s: float | None = None) -> None:
        """Block until the arm stops moving, polling the controller on our clock (default bound: the deadline
        of the last move started with wait=False). On timeout the arm is stopped and ArmTimeout raised; a
        controller error during the motion raises its ArmError; a stop() just ends the wait."""
        self._require_api()
        now = self.clock.now()
        if timeout_s is None:
            deadline = self._motion_deadline if self._motion_deadline is not None else now + self.motion_margin_s
        else:
            deadline = now + float(timeout_s)
        started = self._motion_started_t if self._motion_started_t is not None else now
        seen_moving, idle_polls = False, 0
        while True:
            state = self._get_state()
            if state == 1:
                seen_moving, idle_polls = True, 0
            else:
                err, _ = self._fresh_errors()
                if err:
                    raise self._controller_exception(err, "motion")
                idle_polls += 1
                # Idle twice after having moved (or for 0.3 s if it never showed motion), or stopped.
                if state >= 3 or (idle_polls >= 2 and (seen_moving or self.clock.now() - started >= 0.3)):
                    self._motion_deadline = None
                    return
            if self.clock.now() >= deadline:
                self.stop()
                raise ArmTimeout("xArm motion still running at its deadline: the arm has been stopped", code=100)
            self.clock.sleep(0.02)

    def stop(self) -> None:
        """Stop all arm motion at once: set_state(4), confirmed by reading the state (bounded). The arm holds
        where it is; the next motion command re-arms it (set_state(0))."""
        api = self._require_api()      # deliberately no lock: this must interrupt a waiting move
        self._stopped_by_us = True
        self._motion_deadline = None
        code, _ = _split(api.set_state(4))
        if code == -1:
            self._raise_for(code, "stop")
        deadline = self.clock.now() + min(1.0, self.command_timeout_s)
        while True:
            scode, state = _split(api.get_state())
            if scode != 0 or state == 4 or self.clock.now() >= deadline:
                break
            api.set_state(4)
            self.clock.sleep(0.02)

    # ----------------------------------------------------------------------------------------- gripper
    def _read_gripper_pos(self, what: str = "gripper read") -> float:
        api = self._require_api()
        ret = api.get_gripper_position()
        if not isinstance(ret, (tuple, list)):
            # Quirk: a bare int (102) instead of (code, pos) while the gripper has a fault.
            raise self._gripper_exception(what, int(ret) if isinstance(ret, int) else 102)
        code, pos = _split(ret)
        self._raise_for(code, what)
        if pos is None or not isinstance(pos, (int, float)):
            raise self._gripper_exception(what, 102)
        return float(pos)

    def set_gripper_mm(self, opening_mm: float, wait: bool = True, timeout_s: float | None = None,
                       speed: float | None = None) -> None:
        """Command the finger opening (mm, through the calibration table). With wait=True, poll the position
        until it reaches the target or stops changing for gripper_settle_s (stalled on an object); bounded by
        timeout_s (default gripper_timeout_s) on our clock."""
        api = self._require_api()
        lo = self.table.mm_range[0]
        if not (isinstance(opening_mm, (int, float)) and math.isfinite(opening_mm)) or \
                not lo <= opening_mm <= self.max_opening_mm:
            raise GripperError(f"gripper opening {opening_mm!r} mm refused: usable range is [{lo:g}, "
                               f"{self.max_opening_mm:g}] mm ([gripper] max_opening_mm)")
        try:
            target = self.table.to_pos(float(opening_mm))
        except GripperRangeError as exc:
            raise GripperError(f"gripper opening refused: {exc}") from None
        target_pos = int(round(target))
        sdk_speed = None if speed is None else int(min(max(int(speed), 1), 5000))
        what = f"set_gripper_mm({opening_mm:.1f})"
        with _quiet_stdout():      # the SDK prints 'xArm Gripper ErrorCode' on a fault
            code, _ = _split(api.set_gripper_position(target_pos, wait=False, speed=sdk_speed, auto_enable=False,
                                                      wait_motion=False))
        self._raise_for(code, what)
        if not wait:
            return
        timeout = self.gripper_timeout_s if timeout_s is None else float(timeout_s)
        t0 = self.clock.now()
        deadline = t0 + timeout
        tol, eps = 1.0, 1.5          # SDK units: "arrived" tolerance; change that counts as motion
        ref_pos, ref_t = self._read_gripper_pos(what), t0
        while True:
            self.clock.sleep(self.gripper_poll_s)
            now = self.clock.now()
            pos = self._read_gripper_pos(what)
            if abs(pos - target_pos) <= tol:
                return
            if abs(pos - ref_pos) > eps:
                ref_pos, ref_t = pos, now
            elif now - ref_t >= self.gripper_settle_s and now - t0 >= self.gripper_start_grace_s:
                return              # the fingers stopped short of the target: stalled on the object
            if now >= deadline:
                raise ArmTimeout(f"gripper still moving after {timeout:.1f} s ({what}, at "
                                 f"{self.table.to_mm(pos):.1f} mm)", code=100)

    def gripper_mm(self) -> float:
        """The finger opening now (mm), from the gripper's position through the calibration table."""
        return self.table.to_mm(self._read_gripper_pos("gripper_mm"), clamp=True)

    # ------------------------------------------------------------------------------------------ reading
    def pose(self) -> Pose:
        value = self._call("get_position", self._require_api().get_position, is_radian=False)
        if not isinstance(value, (list, tuple)) or len(value) < 6:
            raise ArmError(f"xArm get_position returned {value!r}")
        return tuple(float(v) for v in value[:6])  # type: ignore[return-value]

    def read_state(self) -> ArmState:
        t = self.clock.now()
        pose = self.pose()
        gripper = self.gripper_mm()
        state = self._get_state()
        value = self._call("get_err_warn_code", self._api.get_err_warn_code)
        err, warn = (int(value[0]), int(value[1])) if isinstance(value, (list, tuple)) else (0, 0)
        return ArmState(t_host=t, pose=pose, gripper_mm=gripper, state=state, error_code=err, warn_code=warn)

    def check_fault(self) -> None:
        """Raise if the controller or the gripper reports an error now (read fresh, not the cached report)."""
        api = self._require_api()
        value = self._call("get_err_warn_code", api.get_err_warn_code)
        if isinstance(value, (list, tuple)) and value and int(value[0]):
            raise self._controller_exception(int(value[0]), "check_fault")
        with _quiet_stdout():
            code, gerr = _split(api.get_gripper_err_code())
        self._raise_for(code, "get_gripper_err_code")
        if gerr:
            raise GripperError(f"xArm gripper error G{gerr} ({GRIPPER_ERRORS.get(int(gerr), 'unknown')}): run "
                               f"enable() to clean and re-enable it", code=102)

    def describe(self) -> DeviceInfo:
        api = self._api
        version = str(getattr(api, "version", "") or "") if api is not None else ""
        numbers = getattr(api, "version_number", None) if api is not None else None
        firmware = "v" + ".".join(str(n) for n in numbers) if numbers and all(
            isinstance(n, int) and n >= 0 for n in numbers) else version
        axis = getattr(api, "axis", 7) if api is not None else 7
        extra: dict[str, Any] = {"controller_version": version, "report_type": self.report_type,
                                 "gripper_table": {"pos": list(self.table.pos_points),
                                                   "mm": list(self.table.mm_points)},
                                 "max_opening_mm": self.max_opening_mm, "connected": self.connected}
        if self.connected:
            with contextlib.suppress(Exception), _quiet_stdout():
                gcode, gver = _split(api.get_gripper_version())
                if gcode == 0:
                    extra["gripper_firmware"] = str(gver)
        return DeviceInfo(kind="arm", model=f"xArm{axis}", serial=str(getattr(api, "sn", "") or ""),
                          firmware=firmware, address=self.ip,
                          mode=f"position mode, report {self.report_type}, max {self.max_speed_mm_s:g} mm/s",
                          sdk=f"xarm-python-sdk {sdk_version()}", extra=extra)


def open_xarm(ip: str = "192.168.1.208", *, clock: Clock | None = None, api: Any = None,
              **options: Any) -> XArmDriver:
    """Build an XArmDriver and connect it (NoDevice within connect_timeout_s if nothing answers). Motion
    needs enable() afterwards (kept separate so that `rig devices` can look without switching motors on)."""
    driver = XArmDriver(ip, clock=clock, api=api, **options)
    driver.connect()
    return driver
