"""The xArm 7 + xArm Gripper (G1) driver over `xarm-python-sdk` (drivers.types.ArmGripper).

The SDK reports failures as return codes, prints to stdout, changes the process-wide socket timeout, has loops
without a deadline (set_position's wait-for-sync waits for a controller report as long as the command socket
lives; its pause and command-queue waits too) and gripper calls that lie (a bare int instead of a tuple, "done"
when the fingers stall). This driver is the one place that knows all that (REFERENCE.md section 1):

* Every public call returns or raises within a stated bound (README "Arm driver time bounds"):
  `command_timeout_s` for a query or command (stop() included), the motion timeout (computed from distance,
  speed and acceleration plus a margin, or `timeout_s`) for a motion plus two `command_timeout_s` for a poll
  in flight at the deadline and the stop that ends a failed motion, `gripper_timeout_s` for a waited gripper move,
  `connect_timeout_s` for connect().
  Each SDK call runs on a worker thread that we stop waiting for at the call's deadline (`_SdkCalls`); a
  controller that does not answer becomes ArmCommTimeout, never a hang, and no error path asks again after a
  timeout (no double waits).
* Motion never enters the SDK's waits: set_position(wait=False), then our own polling on our clock. A motion
  that runs out of time, loses the controller or meets a controller error is stopped (set_state(4)) before
  the typed error is raised. The SDK's pause and command-queue waits are switched off (check_is_pause=False,
  check_cmdnum_limit=False); its wait-for-sync cannot be, so a set_position that sits in it past its bound is
  abandoned and the arm stopped, which ends that loop (it returns "not ready" once it sees state 4).
* stop() confirms state 4 by reading it back; when it cannot, it raises ArmStopUnconfirmed ("the arm may still
  be moving: use the emergency stop") and drops the SDK connection, so that no abandoned SDK call can send a
  motion later.
* connect() first checks that a controller answers a version request on port 502 within connect_timeout_s
  (a silent controller would keep the SDK's connect retrying for minutes), so a failed connect leaves no SDK
  thread behind. One case remains: a controller that answers that request and falls silent during the SDK's
  own connect gets NoDevice in time, but the SDK's connect thread then retries its version request for about
  10 s more against the closed connection before it ends (it sends nothing).
* the SDK is imported lazily and quietly: its stdout prints and its stdout log handlers are captured and
  forwarded to the `drivers.xarm.sdk` logger; `socket.setdefaulttimeout` is restored after connect();
* every non-zero return code becomes an ArmError subclass that names the code and its meaning; controller
  errors are read fresh with get_err_warn_code() (the `error_code` property is up to 200 ms stale);
* speeds and accelerations are clamped to the configured maximum; targets outside the safety box are
  refused before anything is sent; gripper openings outside [0, max_opening_mm] are refused;
* the gripper is commanded without the SDK's arm-motion wait (wait_motion=False) and without its wait
  (which returns 0 on a stall): set_gripper_mm polls the position on our clock until the fingers stop;
* the serial number is the arm's own, from get_robot_sn() (the SDK's `sn` is the type code that the
  version string carries, shared by many arms).

Motion and gripper timeouts and `t_host` run on the clock passed in (the simulated rig passes its simulated
clock together with mock.sim_xarm.SimXArmAPI as `api`, or the real SDK connected to mock.xarm_controller); the
bound of a single SDK call runs on the host's monotonic clock, where the SDK's own reply timeouts run.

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
import queue
import socket
import struct
import threading
import time
from typing import Any, Callable, Sequence

from drivers.clock import HOST_CLOCK
from drivers.errors import ArmCommTimeout, ArmError, ArmStopUnconfirmed, ArmTimeout, NoDevice
from drivers.gripper_table import GripperRangeError, GripperTable
from drivers.types import ArmState, Clock, DeviceInfo

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())    # not Python's last-resort stderr: the application decides (rig -v)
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


class ArmJointLimit(ArmControllerError):
    """Controller errors 23/35/38: a joint or the safety boundary reached its limit during a motion."""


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


# ------------------------------------------------------------------------------------ bounded SDK calls


class _Job:
    __slots__ = ("fn", "args", "kwargs", "done", "result", "error")

    def __init__(self, fn: Callable, args: tuple, kwargs: dict):
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.done = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None


class _SdkCalls:
    """Runs SDK calls on worker threads so that the caller can stop waiting at a deadline. A worker whose call
    outlived its caller finishes it (the SDK's own reply timeouts end every single request) and then serves
    the next call; a call never waits for a busy worker, so stop() gets through while a move is stuck. A worker
    that finishes while no other is idle starts a spare first, so the call after an abandoned one rarely pays
    for starting a thread (on a loaded machine that alone can take a good part of a command timeout)."""

    def __init__(self, name: str):
        self._name = name
        self._idle: list[queue.SimpleQueue] = []
        self._lock = threading.Lock()
        self._closed = False

    def _start_worker(self) -> queue.SimpleQueue:
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._work, args=(inbox,), name=self._name, daemon=True).start()
        return inbox

    def submit(self, fn: Callable, args: tuple = (), kwargs: dict | None = None) -> _Job:
        job = _Job(fn, args, kwargs or {})
        with self._lock:
            inbox = self._idle.pop() if self._idle else None
        if inbox is None:
            inbox = self._start_worker()
        inbox.put(job)
        return job

    def _work(self, inbox: queue.SimpleQueue) -> None:
        while True:
            job = inbox.get()
            if job is None:
                return
            try:
                job.result = job.fn(*job.args, **job.kwargs)
            except BaseException as exc:         # handed to the caller, who raises it
                job.error = exc
            job.done.set()
            with self._lock:
                if self._closed:
                    return
                spare = not self._idle           # the other workers are busy (an abandoned call holds one)
            if spare:
                spare_inbox = self._start_worker()
            with self._lock:
                if spare:
                    self._idle.append(spare_inbox)
                self._idle.append(inbox)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for inbox in idle:
            inbox.put(None)


def probe_controller(ip: str, timeout_s: float) -> str:
    """'' when something at `ip` answers a version request on the command port (502) within `timeout_s`, else
    why not. The request is the SDK's own framing (trans id, protocol 2, length, register 1)."""
    deadline = time.monotonic() + timeout_s
    try:
        with socket.create_connection((ip, 502), timeout=max(0.05, timeout_s)) as sock:
            sock.sendall(struct.pack(">HHHB", 1, 2, 1, 1))
            got = b""
            while len(got) < 8:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return f"no reply to a version request within {timeout_s:g} s"
                sock.settimeout(remaining)
                chunk = sock.recv(64)
                if not chunk:
                    return "the controller closed the connection"
                got += chunk
            trans_id, prot_id, _, register = struct.unpack(">HHHB", got[:7])
            if (trans_id, prot_id, register) != (1, 2, 1):
                return "something answered on port 502, but not as an xArm controller"
            return ""
    except socket.timeout:
        return f"no reply within {timeout_s:g} s"
    except OSError as exc:
        return exc.strerror or str(exc)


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
        if not (connect_timeout_s > 0 and command_timeout_s > 0):
            raise ArmConfigError("[arm] connect_timeout_s and command_timeout_s must be > 0")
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
        # api=None: we build the real XArmAPI (probe its address first, bound every call on a worker thread);
        # an api passed in is the in-process simulator, called directly (connect() still bounded).
        self._owns_sdk = api is None
        self._serial = ""
        self._type_code = ""
        self._dropped = False                 # True after an unconfirmed stop, until reconnect()
        self._stopped_by_us = False
        self._motion_deadline: float | None = None
        self._motion_started_t: float | None = None
        self._lock = threading.RLock()
        self._calls = _SdkCalls(f"xarm-call-{ip}")
        self._budget = threading.local()      # the deadline of the public call running in this thread

    # ------------------------------------------------------------------------------- bounded SDK access
    @contextlib.contextmanager
    def _bounded(self, seconds: float, fresh: bool = False):
        """Every SDK call inside this block ends by now + seconds (or the enclosing block's earlier deadline,
        unless `fresh`: the stop that ends a failed motion gets its own bound). Deadlines of SDK calls run on the
        host's monotonic clock, where the SDK's own reply timeouts run (on hardware that is the rig clock; on
        the simulated rig a network call takes wall time whatever the simulation speed); motion deadlines run
        on the rig clock."""
        outer = getattr(self._budget, "deadline", None)
        deadline = time.monotonic() + seconds
        if outer is not None and not fresh:
            deadline = min(deadline, outer)
        self._budget.deadline = deadline
        try:
            yield deadline
        finally:
            self._budget.deadline = outer

    def _sdk(self, what: str, fn: Callable, *args, **kwargs) -> Any:
        """One SDK call, abandoned with ArmCommTimeout at min(now + command_timeout_s, the block's deadline)."""
        outer = getattr(self._budget, "deadline", None)
        if what == "connect" and outer is not None:
            deadline = outer            # the SDK's connect is several exchanges: bounded by connect_timeout_s
        else:
            deadline = time.monotonic() + self.command_timeout_s
            if outer is not None:
                deadline = min(deadline, outer)
        if not self._owns_sdk and what != "connect":
            # The in-process simulator (mock.sim_xarm) answers at once and never blocks: called directly (a
            # hand-off to a worker costs two thread switches, and the simulated physics holds the GIL).
            return fn(*args, **kwargs)
        job = self._calls.submit(fn, args, kwargs)
        if not job.done.wait(max(deadline - time.monotonic(), 0.0)):
            exc = ArmCommTimeout(f"xArm {what}: no reply from the controller at {self.ip} within "
                                 f"{self.command_timeout_s:g} s: check the controller and the cable", code=3)
            exc.pending = job.done              # set once the abandoned SDK call has returned
            raise exc
        if job.error is not None:
            raise ArmError(f"xArm {what}: the SDK raised {type(job.error).__name__}: {job.error}") \
                from job.error
        return job.result

    # ------------------------------------------------------------------------------------ connection
    @property
    def api(self) -> Any:
        """The SDK object (XArmAPI or the simulator); None before connect()."""
        return self._api

    @property
    def connected(self) -> bool:
        return self._api is not None and not self._dropped and bool(self._api.connected)

    def _build_api(self) -> Any:
        XArmAPI, _ = load_sdk()
        with _quiet_stdout():
            # The pause and command-queue waits of the SDK have no deadline: off (we never pause, never queue).
            return XArmAPI(self.ip, is_radian=False, do_not_open=True, report_type=self.report_type,
                           check_joint_limit=self.check_joint_limit, forbid_uds=self.forbid_uds,
                           baud_checkset=self.baud_checkset, check_is_pause=False, check_cmdnum_limit=False)

    def connect(self) -> None:
        """Open the command and report sockets; NoDevice within connect_timeout_s when nothing answers."""
        with self._lock:
            if self._api is not None and self._api.connected:
                return
            if self._owns_sdk:
                # The SDK's import is local work, not a wait on the arm: done before the budget starts (beside a
                # busy simulator it took seconds, and the connect then failed with a healthy controller).
                load_sdk()
            t0 = time.monotonic()       # a network bound: wall time at any simulation speed (see _bounded)
            if self._owns_sdk:
                why = probe_controller(self.ip, self.connect_timeout_s)
                if why:
                    raise NoDevice(f"xArm at {self.ip} unreachable ({why}): check the cable and [arm] ip in the "
                                   f"config (docs/HARDWARE.md, xArm network)")
            if self._api is None:
                self._api = self._build_api()
            api = self._api
            old_timeout = socket.getdefaulttimeout()
            remaining = self.connect_timeout_s - (time.monotonic() - t0)
            try:
                with _quiet_stdout(), self._bounded(max(remaining, 0.05), fresh=True):
                    try:
                        self._sdk("connect", api.connect)
                        ok = bool(api.connected)
                        why = "not connected"
                    except ArmCommTimeout:
                        ok, why = False, "no answer"
                    except ArmError as exc:             # the SDK raises bare Exception('connect socket failed')
                        ok, why = False, str(exc.__cause__ or exc)
                    if not ok:
                        self._drop_sdk_connection()
                        self._calls.close()         # no thread of ours stays behind either
                        self._calls = _SdkCalls(f"xarm-call-{self.ip}")
                        raise NoDevice(f"xArm at {self.ip} unreachable ({why}): check the cable and [arm] ip in "
                                       f"the config (docs/HARDWARE.md, xArm network)")
            finally:
                socket.setdefaulttimeout(old_timeout)
            with contextlib.suppress(Exception):
                api.set_timeout(self.command_timeout_s)
            self._stopped_by_us = False
            self._serial = ""
            self._type_code = str(getattr(api, "sn", "") or "")     # the version string's field, before the read
            with contextlib.suppress(ArmError), _quiet_stdout(), self._bounded(self.command_timeout_s, fresh=True):
                code, sn = _split(self._sdk("get_robot_sn", api.get_robot_sn))
                if code == 0 and sn:
                    self._serial = str(sn)
            log.info("connected to xArm at %s (%s, serial %s)", self.ip, getattr(api, "version", "?"),
                     self._serial or "unread")

    def _drop_sdk_connection(self, wait: bool = True) -> None:
        """Disconnect the SDK (waiting at most 1 s, or not at all), ending its threads and any SDK loop that an
        abandoned call still runs."""
        api = self._api
        if api is None:
            return
        if not wait:
            self._calls.submit(api.disconnect)
            return
        with contextlib.suppress(ArmError), self._bounded(1.0, fresh=True):
            self._sdk("disconnect", api.disconnect)

    def reconnect(self) -> None:
        """Drop the sockets and connect again (the SDK never reconnects the command socket by itself).
        The controller keeps its state: call enable() afterwards if it reported an error."""
        with self._lock:
            self._drop_sdk_connection()
            self._dropped = False
            self.connect()

    def close(self) -> None:
        """Stop any motion and disconnect, within 2 x command_timeout_s. Safe to call twice."""
        with self._lock:
            api = self._api
            if api is None:
                return
            if api.connected and not self._dropped:
                with contextlib.suppress(ArmError), self._bounded(self.command_timeout_s, fresh=True):
                    if self._sdk("get_state", api.get_state) != (0, 4):
                        self._sdk("set_state(4)", api.set_state, 4)
            self._drop_sdk_connection()
            self._calls.close()

    # ---------------------------------------------------------------------------------------- errors
    def _require_api(self) -> Any:
        if self._api is None:
            raise ArmNotConnected(f"xArm at {self.ip} is not connected: call connect() first", code=-1)
        if self._dropped:
            raise ArmNotConnected(f"xArm at {self.ip}: the connection was dropped after a stop that could not be "
                                  f"confirmed; make the arm safe, then reconnect() and enable()", code=-1)
        return self._api

    def _fresh_errors(self) -> tuple[int, int]:
        """(controller error, warning) read from the controller now; (0, 0) when unreadable."""
        try:
            code, value = _split(self._sdk("get_err_warn_code", self._api.get_err_warn_code))
        except ArmError:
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
        if err in (23, 35, 38):
            return ArmJointLimit(f"xArm limit reached (controller error C{err}: {meaning}) during {what}: the arm "
                                 f"stopped; move it back inside its range, then run enable()", code=code,
                                 controller_error=err)
        return ArmControllerError(f"xArm controller error C{err} ({meaning}) during {what}: the arm stopped; "
                                  f"fix the cause, then run enable()", code=code, controller_error=err)

    def _gripper_exception(self, what: str, code: int | None = 102) -> ArmError:
        gcode, gerr = -1, 0
        with contextlib.suppress(ArmError):
            gcode, gerr = _split(self._sdk("get_gripper_err_code", self._api.get_gripper_err_code))
        err, _ = self._fresh_errors()
        if err:
            return self._controller_exception(err, what, code)
        detail = f"gripper error G{gerr}: {GRIPPER_ERRORS.get(int(gerr or 0), 'unknown')}" if gcode == 0 and gerr \
            else "gripper error code unreadable"
        return GripperError(f"xArm gripper fault during {what} (code {code}: {code_meaning(code or 102)}; "
                            f"{detail}): run enable() to clean and re-enable it", code=code)

    def _raise_for(self, code: int, what: str) -> None:
        """Turn a non-zero SDK code into the matching ArmError (controller errors are read fresh, except after a
        reply timeout: asking a controller that did not answer again would only double the wait)."""
        if code == 0:
            return
        if code == -1 or not self._api.connected:
            raise ArmNotConnected(f"xArm {what} failed: not connected (code -1): check the cable, then call "
                                  f"reconnect()", code=-1)
        if code == 3:
            raise ArmCommTimeout(f"xArm {what}: the controller did not reply (code 3: {code_meaning(3)}) within "
                                 f"{self.command_timeout_s:g} s: check the controller and the cable", code=3)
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
        """Call one SDK method (bounded); raise on a non-zero code; return the value part of the reply."""
        self._require_api()
        code, value = _split(self._sdk(what, fn, *args, **kwargs))
        self._raise_for(code, what)
        return value

    # ----------------------------------------------------------------------------------------- enable
    def _get_state(self) -> int:
        return int(self._call("get_state", self._api.get_state))

    def enable(self) -> None:
        """Clear errors and warnings, enable the motors, position mode, ready state; enable the gripper.
        Bound: 2 x command_timeout_s (motion_enable alone may take a second on the arm)."""
        api = self._require_api()
        with self._lock, self._bounded(2 * self.command_timeout_s):
            self._call("clean_error", api.clean_error)
            self._call("clean_warn", api.clean_warn)
            gcode, gerr = _split(self._sdk("get_gripper_err_code", api.get_gripper_err_code))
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
                    raise ArmNotReady("xArm did not become ready after enable: check the emergency stop and the "
                                      "controller", code=9)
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

    def motion_timeout(self, duration: float, timeout_s: float | None = None) -> float:
        """The bound of a motion of `duration` seconds: `timeout_s`, or 1.25 x duration + motion_margin_s."""
        if timeout_s is not None:
            if not timeout_s > 0:
                raise ArmLimitError(f"xArm motion timeout must be > 0 (got {timeout_s})")
            return float(timeout_s)
        return duration * 1.25 + self.motion_margin_s

    def _stop_after(self, exc: ArmError, pending: threading.Event | None = None) -> None:
        """A motion failed: stop the arm (its own bound), then raise `exc`, or ArmStopUnconfirmed from it.
        `pending`: an abandoned SDK motion call. Once the arm is stopped it returns (the SDK's wait-for-sync
        sees state 4); if it has not within command_timeout_s, it could still send its motion once reports
        resume, so the connection is dropped."""
        try:
            self.stop()
        except ArmStopUnconfirmed as unconfirmed:
            raise ArmStopUnconfirmed(f"{exc}; and then {unconfirmed}", code=exc.code,
                                     controller_error=exc.controller_error) from exc
        if pending is not None and not pending.wait(self.command_timeout_s):
            self._dropped = True
            self._drop_sdk_connection(wait=False)
            raise type(exc)(f"{exc}; the SDK's motion call did not return after the stop, so the connection was "
                            f"dropped: reconnect() and enable()", code=exc.code) from None
        raise exc

    def _move(self, target: Pose, speed: float, acc: float, timeout_s: float | None, wait: bool,
              what: str) -> None:
        api = self._require_api()
        speed, acc = self._clamp(speed, acc)
        # The lock covers the checks and the command, never the wait: stop() must get through at any time.
        with self._lock:
            t0 = self.clock.now()
            try:
                with self._bounded(self.command_timeout_s):
                    self._ensure_ready(what)
                    start = self.pose()
            except ArmCommTimeout as exc:
                self._stop_after(exc)      # a motion was asked for and the controller is silent: say so
            timeout = self.motion_timeout(self.expected_duration(start, target, speed, acc), timeout_s)
            deadline = t0 + timeout
            x, y, z, roll, pitch, yaw = target
            self._motion_started_t = self.clock.now()
            self._motion_deadline = deadline
            self._stopped_by_us = False
            try:
                with self._bounded(min(self.command_timeout_s, deadline - self.clock.now())):
                    code, _ = _split(self._sdk(what, api.set_position, x=x, y=y, z=z, roll=roll, pitch=pitch,
                                               yaw=yaw, speed=speed, mvacc=acc, relative=False, is_radian=False,
                                               wait=False))
                    if code != 0:
                        self._after_motion_failure(code, what)
            except ArmCommTimeout as exc:
                # The SDK is stuck (no reply, or in its wait for a controller report): stop the arm, which also
                # ends that wait, then say so.
                self._stop_after(ArmTimeout(f"xArm {what}: the motion command was not accepted within "
                                            f"{self.command_timeout_s:g} s ({exc}); the arm has been stopped",
                                            code=3), pending=getattr(exc, "pending", None))
            except ArmError as exc:
                if not isinstance(exc, (ArmNotReady, ArmLimitError, ArmInterrupted, ArmNotConnected)):
                    self._stop_after(exc)
                raise
        if wait:
            self._wait_idle(deadline, what, interrupted_raises=True)

    def _after_motion_failure(self, code: int, what: str) -> None:
        if code != 3:
            err, _ = self._fresh_errors()
            if err:
                raise self._controller_exception(err, what, code)
        if code == -9 and self._stopped_by_us:
            raise ArmInterrupted(f"xArm {what} interrupted: stop() was called", code=code)
        self._raise_for(code, what)

    def _wait_idle(self, deadline: float, what: str, interrupted_raises: bool) -> None:
        """Poll the controller on our clock until the motion has ended, at most until `deadline`. Timeout, a lost
        controller and a controller error stop the arm and raise; our own stop() raises ArmInterrupted (a move)
        or just ends the wait (wait_motion)."""
        started = self._motion_started_t if self._motion_started_t is not None else self.clock.now()
        seen_moving, idle_polls = False, 0
        try:
            while True:
                with self._bounded(self.command_timeout_s):       # one poll: state, and errors when not moving
                    state = self._get_state()
                    if state == 1:
                        seen_moving, idle_polls = True, 0
                    else:
                        err, _ = self._fresh_errors()
                        if err:
                            raise self._controller_exception(err, what)
                        if state >= 3 and self._stopped_by_us:
                            self._motion_deadline = None
                            if interrupted_raises:
                                raise ArmInterrupted(f"xArm {what} interrupted: stop() was called", code=-9)
                            return
                        idle_polls += 1
                        # Idle twice after having moved (or for 0.3 s if it never showed motion), or stopped.
                        if state >= 3 or (idle_polls >= 2 and (seen_moving or self.clock.now() - started >= 0.3)):
                            self._motion_deadline = None
                            return
                if self.clock.now() >= deadline:
                    # Only an arm that still moved at this last poll has run out of time (this thread may have
                    # been descheduled past the end of the motion, with one idle poll seen instead of two).
                    if state != 1:
                        self._motion_deadline = None
                        return
                    raise ArmTimeout(f"xArm {what} still running at its deadline "
                                     f"({deadline - started:.1f} s): the arm has been stopped", code=100)
                self.clock.sleep(0.02)
        except ArmInterrupted:
            raise
        except ArmError as exc:
            self._motion_deadline = None
            self._stop_after(exc)

    def move_to(self, pose: Sequence[float], speed_mm_s: float, acc_mm_s2: float,
                timeout_s: float | None = None) -> None:
        """Linear move to a Cartesian pose; blocks until it ends. Bound: the motion timeout (`timeout_s` or the
        computed duration x 1.25 + motion_margin_s), plus 2 x command_timeout_s (a poll in flight, the stop).
        Raises ArmLimitError before sending anything if the target is outside the box."""
        target = self._check_pose(pose, "move_to")
        self._move(target, speed_mm_s, acc_mm_s2, timeout_s, wait=True, what="move_to")

    def move_z(self, dz_mm: float, speed_mm_s: float, acc_mm_s2: float, timeout_s: float | None = None,
               wait: bool = True) -> None:
        """Relative move along the base z axis (bound as move_to). With wait=False it returns once the motion
        started (bound: command_timeout_s, plus two for the stop after a failure): poll read_state() /
        wait_motion() and call stop() to end it early (the slip reflex)."""
        if not math.isfinite(dz_mm):
            raise ArmLimitError(f"xArm move_z: dz must be a finite number (got {dz_mm})")
        try:
            here = self.pose()
        except ArmCommTimeout as exc:
            self._stop_after(exc)
        target = self._check_pose((here[0], here[1], here[2] + float(dz_mm), *here[3:]), "move_z")
        self._move(target, speed_mm_s, acc_mm_s2, timeout_s, wait=wait, what=f"move_z({dz_mm:+.1f} mm)")

    def wait_motion(self, timeout_s: float | None = None) -> None:
        """Block until the arm stops moving, polling the controller on our clock (default bound: the deadline
        of the last move started with wait=False), plus 2 x command_timeout_s (a poll in flight, the stop). On
        timeout the arm is stopped and ArmTimeout raised; a controller error during the motion stops the arm
        and raises its ArmError; a stop() just ends the wait."""
        self._require_api()
        now = self.clock.now()
        if timeout_s is None:
            deadline = self._motion_deadline if self._motion_deadline is not None else now + self.motion_margin_s
        else:
            deadline = now + float(timeout_s)
        self._wait_idle(deadline, "motion", interrupted_raises=False)

    def stop(self) -> None:
        """Stop all arm motion at once: set_state(4), confirmed by reading state 4 back, within
        command_timeout_s. When the stop cannot be confirmed: ArmStopUnconfirmed (the arm may still be moving)
        and the SDK connection is dropped. The arm holds where it is; the next motion re-arms it."""
        if self._api is None or self._dropped:
            raise ArmStopUnconfirmed(f"xArm stop could NOT be sent: no connection to {self.ip} - the arm may still "
                                     f"be moving: use the emergency stop", code=-1)
        api = self._api                # deliberately no lock: this must interrupt a waiting move
        self._stopped_by_us = True
        self._motion_deadline = None
        why = ""
        with self._bounded(self.command_timeout_s, fresh=True):
            try:
                code, _ = _split(self._sdk("stop: set_state(4)", api.set_state, 4))
                while True:
                    scode, state = _split(self._sdk("stop: get_state", api.get_state))
                    if scode == 0 and state == 4:
                        return
                    if scode != 0:
                        why = f"get_state returned code {scode}: {code_meaning(scode)}"
                        break
                    self.clock.sleep(0.02)
                    self._sdk("stop: set_state(4)", api.set_state, 4)
            except ArmError as exc:
                why = str(exc)
        log.error("xArm stop not confirmed: %s", why)
        self._dropped = True
        self._drop_sdk_connection(wait=False)
        raise ArmStopUnconfirmed(f"xArm stop could NOT be confirmed ({why}): the arm may still be moving - use the "
                                 f"emergency stop; the connection was dropped, reconnect() and enable() once the "
                                 f"arm is safe", code=3)

    # ----------------------------------------------------------------------------------------- gripper
    def _read_gripper_pos(self, what: str = "gripper read") -> float:
        api = self._require_api()
        with _quiet_stdout():
            ret = self._sdk(what, api.get_gripper_position)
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
        until it reaches the target or stops changing for gripper_settle_s (stalled on an object). Bound:
        timeout_s (default gripper_timeout_s) with wait, command_timeout_s without."""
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
        timeout = self.gripper_timeout_s if timeout_s is None else float(timeout_s)
        with self._bounded(timeout if wait else self.command_timeout_s):
            with _quiet_stdout():      # the SDK prints 'xArm Gripper ErrorCode' on a fault
                code, _ = _split(self._sdk(what, api.set_gripper_position, target_pos, wait=False, speed=sdk_speed,
                                           auto_enable=False, wait_motion=False))
            self._raise_for(code, what)
            if not wait:
                return
            t0 = self.clock.now()
            deadline = t0 + timeout
            tol, eps = 1.0, 1.5          # SDK units: "arrived" tolerance; change that counts as motion
            ref_pos, ref_t = self._read_gripper_pos(what), t0
            while True:
                self.clock.sleep(self.gripper_poll_s)
                now = self.clock.now()
                if now >= deadline:
                    raise ArmTimeout(f"gripper still moving after {timeout:.1f} s ({what})", code=100)
                pos = self._read_gripper_pos(what)
                if abs(pos - target_pos) <= tol:
                    return
                if abs(pos - ref_pos) > eps:
                    ref_pos, ref_t = pos, now
                elif now - ref_t >= self.gripper_settle_s and now - t0 >= self.gripper_start_grace_s:
                    return              # the fingers stopped short of the target: stalled on the object

    def gripper_mm(self) -> float:
        """The finger opening now (mm), from the gripper's position through the calibration table."""
        with self._bounded(self.command_timeout_s):
            return self.table.to_mm(self._read_gripper_pos("gripper_mm"), clamp=True)

    # ------------------------------------------------------------------------------------------ reading
    def pose(self) -> Pose:
        """The TCP pose now (bound: command_timeout_s)."""
        with self._bounded(self.command_timeout_s):
            value = self._call("get_position", self._require_api().get_position, is_radian=False)
        if not isinstance(value, (list, tuple)) or len(value) < 6:
            raise ArmError(f"xArm get_position returned {value!r}")
        return tuple(float(v) for v in value[:6])  # type: ignore[return-value]

    def read_state(self) -> ArmState:
        """Pose, opening, state and codes read now (bound: command_timeout_s for all four reads)."""
        t = self.clock.now()
        with self._bounded(self.command_timeout_s):
            pose = self.pose()
            gripper = self.gripper_mm()
            state = self._get_state()
            value = self._call("get_err_warn_code", self._api.get_err_warn_code)
        err, warn = (int(value[0]), int(value[1])) if isinstance(value, (list, tuple)) else (0, 0)
        return ArmState(t_host=t, pose=pose, gripper_mm=gripper, state=state, error_code=err, warn_code=warn)

    def check_fault(self) -> None:
        """Raise if the controller or the gripper reports an error now (read fresh, not the cached report;
        bound: command_timeout_s)."""
        api = self._require_api()
        with self._bounded(self.command_timeout_s):
            value = self._call("get_err_warn_code", api.get_err_warn_code)
            if isinstance(value, (list, tuple)) and value and int(value[0]):
                raise self._controller_exception(int(value[0]), "check_fault")
            with _quiet_stdout():
                code, gerr = _split(self._sdk("get_gripper_err_code", api.get_gripper_err_code))
            self._raise_for(code, "get_gripper_err_code")
        if gerr:
            raise GripperError(f"xArm gripper error G{gerr} ({GRIPPER_ERRORS.get(int(gerr), 'unknown')}): run "
                               f"enable() to clean and re-enable it", code=102)

    @property
    def serial(self) -> str:
        """The arm's serial number as get_robot_sn() read it at connect ('' if unread)."""
        return self._serial

    def describe(self) -> DeviceInfo:
        api = self._api
        version = str(getattr(api, "version", "") or "") if api is not None else ""
        numbers = getattr(api, "version_number", None) if api is not None else None
        firmware = "v" + ".".join(str(n) for n in numbers) if numbers and all(
            isinstance(n, int) and n >= 0 for n in numbers) else version
        axis = getattr(api, "axis", 7) if api is not None else 7
        extra: dict[str, Any] = {"controller_version": version, "report_type": self.report_type,
                                 "type_code": self._type_code,
                                 "gripper_table": {"pos": list(self.table.pos_points),
                                                   "mm": list(self.table.mm_points)},
                                 "max_opening_mm": self.max_opening_mm, "connected": self.connected}
        if self.connected:
            with contextlib.suppress(ArmError), _quiet_stdout(), self._bounded(self.command_timeout_s):
                gcode, gver = _split(self._sdk("get_gripper_version", api.get_gripper_version))
                if gcode == 0:
                    extra["gripper_firmware"] = str(gver)
        return DeviceInfo(kind="arm", model=f"xArm{axis}", serial=self._serial, firmware=firmware, address=self.ip,
                          mode=f"position mode, report {self.report_type}, max {self.max_speed_mm_s:g} mm/s",
                          sdk=f"xarm-python-sdk {sdk_version()}", extra=extra)


def open_xarm(ip: str = "192.168.1.208", *, clock: Clock | None = None, api: Any = None,
              **options: Any) -> XArmDriver:
    """Build an XArmDriver and connect it (NoDevice within connect_timeout_s if nothing answers). Motion
    needs enable() afterwards (kept separate so that `rig devices` can look without switching motors on)."""
    driver = XArmDriver(ip, clock=clock, api=api, **options)
    driver.connect()
    return driver
