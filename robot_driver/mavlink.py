"""A MAVLink 2 ground vehicle (ArduPilot Rover) as a :class:`~robot_driver.base.Base`.

The driver is a ground station (system 255, component 190) talking to the vehicle's autopilot
(system 1, component 1, type GROUND_ROVER) with pymavlink's MAVLink 2 codec over a link of its own:

``udpout:HOST:PORT``  send to the vehicle's UDP port (the driver speaks first);
``udpin:HOST:PORT``   listen (``udp:`` is the same); replies go to the last sender;
``tcp:HOST:PORT``     TCP client (ArduPilot SITL listens on 5760);
anything else        a serial port through pyserial's ``serial_for_url`` (``/dev/ttyUSB0``, a
                     pseudo-terminal, ``socket://host:port``, ``rfc2217://...``) at ``baud``.

Connection sequence (:meth:`MavlinkBase.connect`), in named phases reported to ``on_progress``
(:class:`ConnectProgress`): **link** (open it), **vehicle found** (the autopilot's heartbeat: source
component 1, autopilot != INVALID; heartbeats of our own at 1 Hz from the loop that owns the link, no
thread: when the owner stops polling they stop and the vehicle's GCS failsafe can act), **telemetry**
(LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS and BATTERY_STATUS with MAV_CMD_SET_MESSAGE_INTERVAL; DENIED /
unsupported / unanswered → the legacy REQUEST_DATA_STREAM of that message's group; EKF_STATUS_REPORT and
GPS_RAW_INT where the vehicle has them, to tell what it waits for), all within ``timeout``; then **mode
GUIDED**, **pre-arm wait** and **armed**, within ``arm_timeout`` (90 s by default: an ArduPilot Rover
that has just been switched on refuses to arm in GUIDED for about 40 s, until its EKF has a position).

While connecting the driver is in charge of the mode: whenever the vehicle's heartbeat shows another
mode (ArduPilot resets the mode to INITIAL_MODE, MANUAL by default, at the end of its boot, even when a
ground station set GUIDED during it) it asks for GUIDED again, at most every ``mode_retry_period`` s.
It sends ARM only while the latest heartbeat shows GUIDED and disarmed, at most every
``arm_retry_period`` s; a vehicle found armed in another mode right after our ARM is disarmed at once
(ours, armed in the wrong mode) and the wait goes on. The decision is the pure :func:`arming_action`.
A timeout names the most recent distinct ``Arm:`` / ``PreArm:`` reasons the vehicle gave, its EKF and
GPS state (:class:`PrearmState`), never just the last text. A vehicle that is already armed in another
mode is someone else's: connect refuses it rather than switching it to GUIDED.
:meth:`MavlinkBase.check_armable` runs the same phases without arming (MAV_CMD_RUN_PREARM_CHECKS and
SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health bit, in GUIDED) and says whether the vehicle is armable
now and why not.

Once :meth:`connect` has returned (armed in GUIDED) the mode is the pilot's: a heartbeat in any other
mode (the pilot's switch, a failsafe) stops the setpoints at once (the next :meth:`send_velocity` sends
none; ArduPilot sends a heartbeat the moment its mode changes), is latched in :attr:`status` with the
vehicle's latest text as the likely reason, and is not fought: the driver never asks for GUIDED again
until :meth:`MavlinkBase.resume` is called.

Link loss: no vehicle heartbeat for ``link_timeout`` s, a serial device that vanishes or a TCP link
that closes → :class:`~robot_driver.base.BaseDisconnected` from :meth:`MavlinkBase.poll` /
:meth:`MavlinkBase.send_velocity` and ``status.connected`` False; heartbeats coming back clear it.

Commands: SET_POSITION_TARGET_LOCAL_NED, frame 8 (MAV_FRAME_BODY_NED), type mask 1511 (use vx and
yaw_rate only), ``vx = u1`` (m/s), ``yaw_rate = -u2`` (MAVLink's body frame is FRD: positive yaw rate
is clockwise seen from above; ``u2`` is counter-clockwise positive). The caller sends at least every
:attr:`MavlinkBase.keepalive_period` (0.1 s by default, never above 0.2 s).

Odometry frame (REP 103, right-handed, z up): the origin is the vehicle's position and heading at the
first LOCAL_POSITION_NED + ATTITUDE pair after connecting; x points along the vehicle's heading at
that moment, y to its left, theta counter-clockwise from x. With NED displacement (dn, de) (m) from
the origin and the start yaw psi0 (rad, clockwise from north):
``x = cos(psi0) dn + sin(psi0) de``, ``y = sin(psi0) dn - cos(psi0) de``, ``theta = wrap(-(psi - psi0))``,
``v = cos(psi) vn + sin(psi) ve`` (forward speed, m/s), ``w = -yawspeed`` (rad/s, CCW positive).
A vehicle that starts facing north gets x = north, y = west.

Setpoints go out only while the latest heartbeat shows GUIDED: never in another mode. Disarmed by
someone else, or back in GUIDED after leaving it, the driver sends only zero setpoints until
:meth:`MavlinkBase.resume`. :meth:`stop` is a zero setpoint (the vehicle stays armed in GUIDED, ready
for the next command); :meth:`estop` force-disarms (latched), whatever the mode; :meth:`close` sends
zero, disarms a vehicle still in GUIDED (one that left GUIDED is left to whoever took it) and closes
the link.

Time: read only through ``clock`` (:data:`robot_driver.clock.WALL` by default): stamps, timeouts,
heartbeat periods, waits; the I/O, and the waiting for it, is behind the ``_Link`` objects.

Signing (optional): a 32-byte secret key from a file (32 raw bytes or 64 hex digits) or from an
environment variable (64 hex digits). Every outgoing frame is signed, unsigned or badly signed
incoming frames are rejected. The key is never logged, printed, or part of any message or repr.
"""

from __future__ import annotations

import collections
import hashlib
import logging
import math
import os
import select
import socket
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # pymavlink: MAVLink 2 for every module that imports mavutil after us

import serial  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from robot_driver.base import (  # noqa: E402
    Base,
    BaseDisconnected,
    BaseError,
    BaseInfo,
    BaseStatus,
    Limits,
    Odometry,
    RangeReading,
)
from robot_driver.clock import WALL, Clock  # noqa: E402

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------------
# Protocol constants (MAVLink common.xml / minimal.xml, ArduPilot Rover)

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1

MAV_TYPE_GCS = 6
MAV_TYPE_GROUND_ROVER = 10
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 0x80
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 0x01

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_RUN_PREARM_CHECKS = 401
MAV_CMD_REQUEST_MESSAGE = 512
FORCE_ARM_DISARM_MAGIC = 21196  # ArduPilot: param2 of ARM_DISARM to force a disarm

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

MAV_FRAME_BODY_NED = 8
#: POSITION_TARGET_TYPEMASK: ignore x, y, z, vz, ax, ay, az, yaw → use vx, vy and yaw_rate (ArduPilot's
#: documented "velocity + yaw rate" mask). Acceleration bits must be set or Rover drops the message.
TYPE_MASK_VEL_YAW_RATE = 1 | 2 | 4 | 32 | 64 | 128 | 256 | 1024  # = 1511

#: ArduPilot Rover custom modes (Rover/mode.h).
ROVER_MODES = {
    0: "MANUAL",
    1: "ACRO",
    2: "LEARNING",
    3: "STEERING",
    4: "HOLD",
    5: "LOITER",
    6: "FOLLOW",
    7: "SIMPLE",
    8: "DOCK",
    9: "CIRCLE",
    10: "AUTO",
    11: "RTL",
    12: "SMART_RTL",
    15: "GUIDED",
    16: "INITIALISING",
}
GUIDED = 15
INITIALISING = 16

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_AUTOPILOT_VERSION = 148
MSG_BATTERY_STATUS = 147
#: Telemetry the base asks for, with the legacy REQUEST_DATA_STREAM group that carries it.
TELEMETRY = {
    "LOCAL_POSITION_NED": (MSG_LOCAL_POSITION_NED, 6),  # MAV_DATA_STREAM_POSITION
    "ATTITUDE": (MSG_ATTITUDE, 10),  # MAV_DATA_STREAM_EXTRA1
    "SYS_STATUS": (MSG_SYS_STATUS, 2),  # MAV_DATA_STREAM_EXTENDED_STATUS
    "BATTERY_STATUS": (MSG_BATTERY_STATUS, 12),  # MAV_DATA_STREAM_EXTRA3
}

UINT16_UNKNOWN = 0xFFFF
#: A few MAV_SYS_STATUS_SENSOR bits, for readable fault texts.
SENSOR_NAMES = {
    1: "gyro",
    2: "accel",
    4: "mag",
    8: "baro",
    32: "gps",
    0x8000: "motor_outputs",
    0x10000: "rc_receiver",
    0x200000: "ahrs",
    0x2000000: "logging",
    0x2000000 * 2: "battery",
}

#: SYS_STATUS onboard_control_sensors_*: the vehicle's pre-arm checks (healthy = they pass in this mode)
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000

MSG_GPS_RAW_INT = 24
MSG_EKF_STATUS_REPORT = 193
#: Asked for where the vehicle has them (no legacy fallback: it would slow the group they share with
#: required telemetry), to say what the vehicle waits for before it can arm.
STATE_TELEMETRY = {"EKF_STATUS_REPORT": MSG_EKF_STATUS_REPORT, "GPS_RAW_INT": MSG_GPS_RAW_INT}
STATE_TELEMETRY_RATE = 2.0  # Hz

#: EKF_STATUS_REPORT flags (ESTIMATOR_STATUS_FLAGS)
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_REL = 8
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_POS_VERT_AGL = 64
EKF_CONST_POS_MODE = 128
EKF_PRED_POS_HORIZ_REL = 256
EKF_PRED_POS_HORIZ_ABS = 512
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCHING = 32768

#: GPS_RAW_INT fix_type (GPS_FIX_TYPE)
GPS_FIX_NAMES = {
    0: "no GPS",
    1: "no fix",
    2: "2D fix",
    3: "3D fix",
    4: "DGPS",
    5: "RTK float",
    6: "RTK fixed",
    7: "static",
    8: "PPP",
}

HEARTBEAT_PERIOD = 1.0  # s
#: s after an accepted ARM to wait for the heartbeat that shows it before asking again
ARM_CONFIRM_PERIOD = 1.5
#: s between ARMs once the vehicle reports its pre-arm checks passing (no need to wait arm_retry_period)
ARMABLE_RETRY_PERIOD = 0.25
#: consecutive DENIED / UNSUPPORTED answers to GUIDED (outside INITIALISING) that end the wait at once
MODE_REFUSALS_FATAL = 3

#: s a vehicle must have shown GUIDED before its SYS_STATUS pre-arm bit counts for GUIDED (ArduPilot
#: runs its pre-arm checks about once a second, for the mode it is in)
PREARM_SETTLE = 1.2
#: s :meth:`MavlinkBase.check_armable` looks at the vehicle when it is not asked to wait
PROBE_PERIOD = 3.0
#: s between two MAV_CMD_RUN_PREARM_CHECKS while it looks
PROBE_RUN_PERIOD = 5.0

#: The phases of :meth:`MavlinkBase.connect`, in order (:attr:`ConnectProgress.phase`).
CONNECT_PHASES = ("link", "vehicle found", "telemetry", "mode GUIDED", "pre-arm wait", "armed")


# --------------------------------------------------------------------------------------------------
# Pure helpers


def wrap_angle(a: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@dataclass(frozen=True)
class NedOrigin:
    """Where the odometry frame starts: NED position (m) and yaw (rad, clockwise from north)."""

    north: float
    east: float
    yaw: float


def ned_to_odometry(
    origin: NedOrigin, north: float, east: float, yaw: float, vn: float, ve: float, yawspeed: float
) -> tuple[float, float, float, float, float]:
    """NED pose and rates → (x, y, theta, v, w) in the start-relative REP-103 odometry frame.

    Inputs: position (m, NED, the same local origin as ``origin``), yaw (rad, clockwise from north),
    velocity (m/s, NED), yawspeed (rad/s, about the FRD body z axis, i.e. clockwise positive).
    Output: x forward at start, y left, theta CCW (rad, wrapped to (-pi, pi]), v forward speed (m/s),
    w yaw rate (rad/s, CCW positive). See the module docstring for the formulas.
    """
    dn, de = north - origin.north, east - origin.east
    c0, s0 = math.cos(origin.yaw), math.sin(origin.yaw)
    x = c0 * dn + s0 * de
    y = s0 * dn - c0 * de
    theta = wrap_angle(-(yaw - origin.yaw))
    v = math.cos(yaw) * vn + math.sin(yaw) * ve
    return x, y, theta, v, -yawspeed


def setpoint_fields(u1: float, u2: float) -> dict[str, float | int]:
    """The SET_POSITION_TARGET_LOCAL_NED fields for (u1 m/s forward, u2 rad/s CCW): frame BODY_NED,
    mask 1511, vx = u1, vy = 0, yaw_rate = -u2 (MAVLink FRD: clockwise positive)."""
    if not (math.isfinite(u1) and math.isfinite(u2)):
        raise BaseError(f"velocity command must be finite, got u1={u1!r} m/s, u2={u2!r} rad/s")
    return {
        "coordinate_frame": MAV_FRAME_BODY_NED,
        "type_mask": TYPE_MASK_VEL_YAW_RATE,
        "vx": float(u1),
        "vy": 0.0,
        "vz": 0.0,
        "yaw_rate": -float(u2),
    }


def parse_signing_key(data: bytes, source: str) -> bytes:
    """A 32-byte MAVLink 2 secret key from 32 raw bytes or 64 hex digits (surrounding whitespace
    ignored). Raises BaseError naming ``source`` and the length found — never the key's content."""
    if len(data) == 32:
        return bytes(data)
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise BaseError(f"signing key in {source}: 64 characters but not hexadecimal") from None
    raise BaseError(f"signing key in {source}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")


#: the longest signing key file read (64 hex digits with generous white space around them)
MAX_KEY_FILE_BYTES = 4096


def load_signing_key(
    key_file: str | os.PathLike[str] | None = None, key_env: str | None = None
) -> bytes | None:
    """The signing key from ``key_file`` if given, else from environment variable ``key_env`` if that is
    set and non-empty, else None (no signing). A named file that does not exist is an error."""
    if key_file:
        p = Path(key_file).expanduser()
        try:
            with open(p, "rb") as f:  # a key is 32 bytes or 64 hex digits: read no further than a little more
                data = f.read(MAX_KEY_FILE_BYTES + 1)
        except OSError as e:
            raise BaseError(f"signing key file {p}: cannot read ({e.strerror or e})") from None
        if len(data) > MAX_KEY_FILE_BYTES:
            raise BaseError(f"signing key file {p}: more than {MAX_KEY_FILE_BYTES} bytes; expected 32 raw "
                            "bytes or 64 hex digits")
        return parse_signing_key(data, f"file {p}")
    if key_env:
        value = os.environ.get(key_env, "")
        if value.strip():
            return parse_signing_key(value.encode("utf-8", "replace"), f"environment variable {key_env}")
    return None


def check_signature_first(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check in the order of the reference C library: the SHA-256 signature first,
    then the stream's timestamp (newer than the last accepted one; a new stream at most a minute behind
    our clock). pymavlink's own check records a stream's timestamp before it checks the signature, so a
    single forged frame with a far-future timestamp would make every genuine frame after it "old"."""
    signing = mav.signing
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    link_id = msgbuf[-13]
    timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
    stream = (link_id, src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # replayed or reordered
    if last is None and timestamp + 6_000_000 < signing.timestamp:
        return False  # a new stream more than a minute old
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


# --------------------------------------------------------------------------------------------------
# Pure decision logic and readings of the vehicle's state (no I/O, no clock)


def arm_reason(text: str) -> str | None:
    """The reason in an ArduPilot arming-check text: ``Arm: X`` (an arming attempt) and ``PreArm: X``
    (the periodic check, MAV_CMD_RUN_PREARM_CHECKS) both give ``X``; any other text gives None."""
    for prefix in ("PreArm: ", "Arm: "):
        if text.startswith(prefix):
            reason = text[len(prefix) :].strip()
            return reason or None
    return None


def recent_reasons(
    events: Sequence[tuple[float, str]], now: float, limit: int = 4, window: float = 6.0
) -> list[str]:
    """The vehicle's current reasons from ``events`` ((time s, reason), oldest first): the distinct
    reasons last heard within ``window`` s of the newest one (the last arming attempt or two; older
    ones were resolved or no longer checked), newest first, at most ``limit``. A reason heard more than
    10 s before ``now`` says how old it is ("X (25 s ago)")."""
    if not events:
        return []
    newest = events[-1][0]
    seen: set[str] = set()
    out: list[str] = []
    for t, reason in reversed(events):
        if newest - t > window or len(out) >= limit:
            break
        if reason in seen:
            continue
        seen.add(reason)
        age = now - t
        out.append(reason if age <= 10.0 else f"{reason} ({age:.0f} s ago)")
    return out


def ekf_has_position(flags: int, armed: bool = False) -> bool:
    """ArduPilot Rover's own test (``ekf_position_ok``): disarmed, a predicted horizontal position
    (absolute or relative) is enough; armed, it needs a horizontal position and no constant-position
    mode."""
    if flags & EKF_UNINITIALIZED:
        return False
    if not armed:
        return bool(flags & (EKF_PRED_POS_HORIZ_ABS | EKF_PRED_POS_HORIZ_REL))
    return bool(flags & (EKF_POS_HORIZ_ABS | EKF_POS_HORIZ_REL)) and not flags & EKF_CONST_POS_MODE


def ekf_summary(flags: int | None) -> str:
    """EKF_STATUS_REPORT flags in words: what the estimate has, and the position it lacks."""
    if flags is None:
        return "not reported"
    if flags & EKF_UNINITIALIZED or not flags & EKF_ATTITUDE:
        return "not initialised"
    has = ["attitude"]
    if flags & EKF_VELOCITY_HORIZ:
        has.append("velocity")
    if flags & EKF_POS_HORIZ_ABS:
        has.append("position (absolute)")
    elif flags & EKF_POS_HORIZ_REL:
        has.append("position (relative)")
    text = ", ".join(has)
    if not flags & (EKF_POS_HORIZ_ABS | EKF_POS_HORIZ_REL):
        text += "; no horizontal position"
    if flags & EKF_CONST_POS_MODE:
        text += " (constant-position mode)"
    if flags & EKF_GPS_GLITCHING:
        text += "; GPS glitching"
    return text


def gps_summary(fix_type: int | None, satellites: int | None) -> str:
    """GPS_RAW_INT in words: ``3D fix, 10 satellites``, ``no fix, 0 satellites``, ``no GPS``."""
    if fix_type is None:
        return "not reported"
    name = GPS_FIX_NAMES.get(fix_type, f"fix type {fix_type}")
    if fix_type == 0 or satellites is None or satellites == 255:
        return name
    return f"{name}, {satellites} satellites"


@dataclass(frozen=True)
class ArmView:
    """What :func:`arming_action` decides from: the latest heartbeat and our own requests (times in s
    on one clock; -inf = never)."""

    now: float
    mode: int | None  #: custom mode of the latest vehicle heartbeat (None: none yet)
    armed: bool  #: its SAFETY_ARMED flag
    last_mode_request: float  #: when we last asked for GUIDED
    last_arm_request: float  #: when we last sent ARM
    arm_answer: int | None  #: the final COMMAND_ACK result to that ARM, None while unanswered
    arm_answer_time: float  #: when that answer came
    last_disarm_request: float  #: when we last sent a disarm from this loop
    we_sent_arm: bool  #: we sent at least one ARM in this wait
    armable: bool  #: the vehicle reports its pre-arm checks passing in GUIDED (:class:`PrearmState`)
    mode_retry_period: float
    arm_retry_period: float
    ack_timeout: float


def arming_action(v: ArmView) -> str:
    """The next step of the wait for "armed in GUIDED": ``done``; ``set_mode`` (ask for GUIDED);
    ``arm``; ``disarm`` (armed in another mode right after our ARM: ours, in the wrong mode);
    ``foreign`` (armed in another mode and we never sent ARM: someone else's vehicle); ``wait``.

    ARM only while the latest heartbeat shows GUIDED and disarmed, never while an earlier ARM is
    unanswered or accepted but not yet shown; GUIDED is asked for whenever the heartbeat shows another
    mode, at most every ``mode_retry_period``; ARM at most every ``arm_retry_period``, or every
    :data:`ARMABLE_RETRY_PERIOD` once the vehicle reports its pre-arm checks passing."""
    if v.armed:
        if v.mode == GUIDED:
            return "done"
        if not v.we_sent_arm:
            return "foreign"
        return "disarm" if v.now - v.last_disarm_request >= v.ack_timeout else "wait"
    if v.mode != GUIDED:
        return "set_mode" if v.now - v.last_mode_request >= v.mode_retry_period else "wait"
    if v.last_arm_request > -math.inf:
        if v.arm_answer is None and v.now - v.last_arm_request < v.ack_timeout:
            return "wait"  # the answer is on its way
        if v.arm_answer == MAV_RESULT_ACCEPTED and v.now - v.arm_answer_time < ARM_CONFIRM_PERIOD:
            return "wait"  # accepted: the heartbeat will show it
    period = min(v.arm_retry_period, ARMABLE_RETRY_PERIOD) if v.armable else v.arm_retry_period
    return "arm" if v.now - v.last_arm_request >= period else "wait"


@dataclass(frozen=True)
class PrearmState:
    """What the vehicle says about arming, in words (:meth:`MavlinkBase.prearm_state`)."""

    mode: str  #: its flight mode now ("" before the first heartbeat)
    armed: bool
    armable: bool | None  #: its pre-arm checks pass now in GUIDED (None: not known yet)
    reasons: tuple[str, ...]  #: the most recent distinct Arm:/PreArm: reasons, newest first
    ekf: str  #: :func:`ekf_summary` of the latest EKF_STATUS_REPORT
    gps: str  #: :func:`gps_summary` of the latest GPS_RAW_INT
    prearm_check: bool | None  #: SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK healthy (None: not reported)

    def summary(self) -> str:
        """One line: mode, the reasons, EKF, GPS."""
        parts = [f"{self.mode or 'no heartbeat'}, {'armed' if self.armed else 'disarmed'}"]
        if self.armable is True:
            parts.append("armable")
        elif self.prearm_check is False:
            parts.append("pre-arm checks failing")
        if self.reasons:
            parts.append("vehicle says: " + "; ".join(self.reasons))
        parts.append(f"EKF: {self.ekf}")
        parts.append(f"GPS: {self.gps}")
        return " | ".join(parts)


@dataclass(frozen=True)
class ConnectProgress:
    """One progress report of :meth:`MavlinkBase.connect` / :meth:`MavlinkBase.check_armable`."""

    phase: str  #: one of :data:`CONNECT_PHASES`
    elapsed: float  #: s since the call began
    waited: float  #: s spent in the phase's budget (the link phases or the arming wait)
    budget: float  #: that budget, s
    detail: str = ""  #: what the vehicle says, one line

    def line(self) -> str:
        """``[ 12.3 s] pre-arm wait (12/90 s): GUIDED, disarmed | vehicle says: ...``"""
        head = f"[{self.elapsed:5.1f} s] {self.phase}"
        if self.phase not in ("link", "armed"):
            head += f" ({self.waited:.0f}/{self.budget:.0f} s)"
        return head + (f": {self.detail}" if self.detail else "")


ProgressCallback = Callable[[ConnectProgress], None]


# --------------------------------------------------------------------------------------------------
# Range sensors: DISTANCE_SENSOR and OBSTACLE_DISTANCE → readings for the obstacle guard (pure)

MSG_DISTANCE_SENSOR = 132
MSG_OBSTACLE_DISTANCE = 330
SENSOR_MESSAGES = ("DISTANCE_SENSOR", "OBSTACLE_DISTANCE")
#: MAV_SENSOR_ORIENTATION values of a horizontal sensor → its heading, deg clockwise from ahead (FRD)
SENSOR_YAW_DEG = {0: 0.0, 1: 45.0, 2: 90.0, 3: 135.0, 4: 180.0, 5: 225.0, 6: 270.0, 7: 315.0}
#: deg: a DISTANCE_SENSOR whose orientation is farther than this from its configured heading is refused
ORIENTATION_TOLERANCE_DEG = 22.5
#: DISTANCE_SENSOR covariance (cm²) that means "unknown" (MAVLink: UINT8_MAX)
COVARIANCE_UNKNOWN = 255
SIGNAL_INVALID = 1  #: DISTANCE_SENSOR signal_quality: 0 unknown, 1 invalid signal, 100 perfect
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
SECTOR_DEG = 5.0  #: width of one OBSTACLE_DISTANCE sector of the base configuration (72 of them)


@dataclass(frozen=True)
class SensorDecode:
    """What one DISTANCE_SENSOR or OBSTACLE_DISTANCE gives the guard.

    ``readings``: (index in the base configuration's ``sensors.specs``, range m) — a range at or above
    the spec's ``max_range`` is "no echo" (nothing along that beam within its range), one below
    ``min_range`` an obstacle at least that close; ``errors``: values or packets counted and ignored
    (out of range, malformed, refused); ``unused``: values the guard does not use (a sensor id or
    sector the configuration does not name, an "unknown / not used" distance); ``reason``: why the
    whole packet was refused ("" when it was not)."""

    readings: tuple[tuple[int, float], ...] = ()
    errors: int = 0
    unused: int = 0
    reason: str = ""


def _cw_deg(heading_ccw_rad: float) -> float:
    """A spec's heading (rad, counter-clockwise) as deg clockwise from ahead, in [0, 360)."""
    return (-math.degrees(heading_ccw_rad)) % 360.0


def _angle_diff(a: float, b: float) -> float:
    """|a - b| in degrees, wrapped to [0, 180]."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


def decode_distance_sensor(
    sensors: Any, sensor_id: int, orientation: int, min_cm: int, max_cm: int, current_cm: int,
    covariance: int = COVARIANCE_UNKNOWN, signal_quality: int = 0,
) -> SensorDecode:
    """One DISTANCE_SENSOR (distances in cm, as on the wire) for the rangefinders of ``sensors`` (a
    :class:`robot_driver.models.BaseSensors`: ``rangefinder_index`` id → spec).

    * an id the configuration does not list: unused (another sensor of the vehicle: downward, ...);
    * refused and counted: an orientation that is not horizontal or is more than
      :data:`ORIENTATION_TOLERANCE_DEG` from the configured heading (the wrong sensor, or the wrong
      file), ``max_distance`` 0 or not above ``min_distance``, ``current_distance`` 65535, a
      ``signal_quality`` of 1 (invalid signal);
    * ``current_distance`` above ``max_distance``: no echo within the sensor's range — read as an
      obstacle at ``max_distance`` when that is shorter than the configuration's ``max_range`` (never
      "free" farther than the sensor sees);
    * below ``min_distance`` (0 included): an obstacle that close (the guard counts it at its
      ``min_range``);
    * otherwise the distance less two standard deviations (``covariance`` is the variance in cm²;
      255 = unknown: nothing taken off), never below 0."""
    index = getattr(sensors, "rangefinder_index", {}) or {}
    k = index.get(int(sensor_id))
    if k is None:
        return SensorDecode(unused=1)
    spec = sensors.specs[k]
    yaw = SENSOR_YAW_DEG.get(int(orientation))
    if yaw is None:
        return SensorDecode(errors=1, reason=f"rangefinder {sensor_id}: orientation {orientation} is not a "
                                             f"horizontal one (MAV_SENSOR_ROTATION_NONE .. YAW_315)")
    if _angle_diff(yaw, _cw_deg(spec.heading)) > ORIENTATION_TOLERANCE_DEG:
        return SensorDecode(errors=1, reason=f"rangefinder {sensor_id}: orientation {yaw:g} deg clockwise, "
                                             f"the base file says {_cw_deg(spec.heading):g} deg")
    if max_cm <= 0 or min_cm >= max_cm:
        return SensorDecode(errors=1, reason=f"rangefinder {sensor_id}: min_distance {min_cm} cm, "
                                             f"max_distance {max_cm} cm (expected 0 <= min < max)")
    if current_cm >= 0xFFFF or current_cm < 0:
        return SensorDecode(errors=1, reason=f"rangefinder {sensor_id}: current_distance {current_cm} cm")
    if signal_quality == SIGNAL_INVALID:
        return SensorDecode(errors=1, reason=f"rangefinder {sensor_id}: signal quality 1 (invalid signal)")
    if current_cm > max_cm:
        r = min(max_cm / 100.0, spec.max_range)
    else:
        sigma = math.sqrt(covariance) if 0 <= covariance < COVARIANCE_UNKNOWN else 0.0
        r = min(max(0.0, current_cm - 2.0 * sigma) / 100.0, spec.max_range)
    return SensorDecode(readings=((k, r),))


def sector_specs(sensors: Any) -> list[tuple[int, float]]:
    """(spec index, centre deg clockwise from ahead) of the OBSTACLE_DISTANCE sectors of ``sensors``."""
    sr = getattr(sensors, "sector_range", None)
    if not sr:
        return []
    first, count = sr[0], sr[1]
    return [(k, _cw_deg(sensors.specs[k].heading)) for k in range(first, first + count)]


def decode_obstacle_distance(
    sensors: Any, distances: Sequence[int], min_cm: int, max_cm: int, increment: int,
    increment_f: float = 0.0, angle_offset: float = 0.0, frame: int = MAV_FRAME_GLOBAL,
    yaw: float | None = None,
) -> SensorDecode:
    """One OBSTACLE_DISTANCE (distances in cm) for the sectors of ``sensors`` (``sector_range``:
    :data:`SECTOR_DEG`-wide sectors, centre ``i·5°`` clockwise from ahead).

    Element ``j`` lies at ``angle_offset + j·inc`` degrees clockwise (``inc`` = ``increment_f`` when
    it is not 0, else ``increment``), from ahead in ``MAV_FRAME_BODY_FRD`` or from north in
    ``MAV_FRAME_GLOBAL`` / ``LOCAL_NED`` (then the vehicle's ``yaw``, rad clockwise from north, turns it
    into the body frame; refused without one). Its value: 65535 unknown / not used; ``max_distance +
    1`` no obstacle; above that out of range (counted, that element ignored); 0 up to ``max_distance``
    an obstacle at that distance (0: touching). A configured sector takes the nearest of the elements
    that overlap it, and only when every one of them is known: a sector the scan does not cover is not
    read (it goes stale in the guard: blocked, never free). "No obstacle" reads as the configuration's
    ``max_range``, or the packet's ``max_distance`` when that is shorter. The whole packet is refused
    (one error) when ``max_distance`` is 0 or not above ``min_distance``, the increment is 0, not finite
    or so wide that the elements span more than a turn, the offset is not finite, or the frame another."""
    targets = sector_specs(sensors)
    if not targets:
        return SensorDecode(unused=len(distances))

    def refuse(why: str) -> SensorDecode:
        return SensorDecode(errors=1, reason=f"OBSTACLE_DISTANCE: {why}")

    if max_cm <= 0 or min_cm >= max_cm:
        return refuse(f"min_distance {min_cm} cm, max_distance {max_cm} cm (expected 0 <= min < max)")
    inc = float(increment_f) if increment_f else float(increment)
    if not math.isfinite(inc) or inc == 0.0 or abs(inc) * len(distances) > 360.0 + 1e-6:
        return refuse(f"increment {increment} / increment_f {increment_f!r} deg: expected a width in (0, "
                      f"{360.0 / max(1, len(distances)):g}] deg")
    if not math.isfinite(angle_offset):
        return refuse(f"angle_offset {angle_offset!r}")
    if frame == MAV_FRAME_BODY_FRD:
        turn = 0.0
    elif frame in (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED):
        if yaw is None or not math.isfinite(yaw):
            return refuse(f"frame {frame} is north-aligned and the vehicle's heading is not known yet")
        turn = math.degrees(yaw)
    else:
        return refuse(f"frame {frame}: expected {MAV_FRAME_GLOBAL}, {MAV_FRAME_LOCAL_NED} or "
                      f"{MAV_FRAME_BODY_FRD}")
    width = abs(inc)
    reach = 0.5 * (width + SECTOR_DEG) - 1e-6  # an element overlaps a sector closer than this (deg)
    values: list[tuple[float, float | None]] = []  # (angle deg clockwise from ahead, m; None = unknown)
    errors = 0
    for j, d in enumerate(distances):
        a = (float(angle_offset) + j * inc - turn) % 360.0
        d = int(d)
        if d == 0xFFFF:
            values.append((a, None))
        elif d > max_cm + 1 or d < 0:
            errors += 1
            values.append((a, None))
        elif d == max_cm + 1:
            values.append((a, math.inf))
        else:
            values.append((a, d / 100.0))
    readings = []
    unused = 0
    for k, centre in targets:
        over = [r for a, r in values if _angle_diff(a, centre) < reach]
        if not over or any(r is None for r in over):
            unused += 1
            continue
        spec = sensors.specs[k]
        near = min(over)
        clear = min(spec.max_range, max_cm / 100.0)  # "no obstacle": as far as the sensor sees
        readings.append((k, clear if math.isinf(near) else min(near, spec.max_range)))
    return SensorDecode(readings=tuple(readings), errors=errors, unused=unused)


# --------------------------------------------------------------------------------------------------
# Links: bytes in, bytes out. Every failure is a BaseDisconnected naming the URL.


class _Link:
    url: str

    def read(self, timeout: float) -> bytes:  # pragma: no cover - interface
        raise NotImplementedError

    def write(self, buf: bytes) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class _SerialLink(_Link):
    def __init__(self, url: str, baud: int) -> None:
        self.url = url
        try:
            self._port = serial.serial_for_url(
                url, baudrate=baud, timeout=0, write_timeout=1.0, dsrdtr=False, rtscts=False, xonxoff=False
            )
        except (serial.SerialException, OSError, ValueError) as e:
            raise BaseError(f"cannot open serial port {url} at {baud} baud: {e}") from None
        try:
            self._fd: int | None = self._port.fileno()
        except Exception:
            self._fd = None

    def read(self, timeout: float) -> bytes:
        try:
            if self._fd is not None:
                ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
                if not ready:
                    return b""
                # readable: read at least one byte, so a vanished device raises instead of spinning
                return self._port.read(max(1, self._port.in_waiting))
            n = self._port.in_waiting
            if not n and timeout > 0:  # no descriptor to select on (socket://, rfc2217://): wait in read
                self._port.timeout = min(timeout, 0.005)
                try:
                    first = self._port.read(1)
                finally:
                    self._port.timeout = 0
                if not first:
                    return b""
                n = self._port.in_waiting
                return first + (self._port.read(n) if n else b"")
            return self._port.read(n) if n else b""
        except (serial.SerialException, OSError, ValueError) as e:
            raise BaseDisconnected(f"serial port {self.url}: read failed ({e})") from None

    def write(self, buf: bytes) -> None:
        try:
            self._port.write(buf)
        except (serial.SerialException, OSError, ValueError) as e:
            raise BaseDisconnected(f"serial port {self.url}: write failed ({e})") from None

    def close(self) -> None:
        try:
            self._port.close()
        except Exception:
            pass


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        raise BaseError(f"link URL {url!r}: expected HOST:PORT after the scheme")
    return host or "0.0.0.0", int(port)


class _UdpLink(_Link):
    def __init__(self, url: str, listen: bool, host: str, port: int) -> None:
        self.url = url
        self._listen = listen
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer: tuple[str, int] | None = None
        self._last_addr: tuple[str, int] | None = None
        try:
            if listen:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((host, port))
            else:
                self._peer = (socket.gethostbyname(host), port)
        except OSError as e:
            self._sock.close()
            raise BaseError(f"cannot open UDP link {url}: {e}") from None
        self._sock.setblocking(False)

    def read(self, timeout: float) -> bytes:
        try:
            if timeout > 0:
                select.select([self._sock], [], [], timeout)
            data, addr = self._sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionRefusedError:
            return b""  # an ICMP "port unreachable" from an earlier send: nobody listening yet
        except OSError as e:
            raise BaseDisconnected(f"UDP link {self.url}: receive failed ({e})") from None
        if self._listen:
            self._last_addr = addr  # becomes the peer only if it holds a frame from the vehicle
        return data

    def confirm_peer(self) -> None:
        """The datagram just read held a good frame from the vehicle: reply to its sender from now on.
        (Replying to whoever sent the last datagram would let any stray packet take the setpoints.)"""
        if self._listen and self._last_addr is not None:
            self._peer = self._last_addr

    def write(self, buf: bytes) -> None:
        if self._peer is None:
            return  # udpin: nobody has spoken to us yet
        try:
            self._sock.sendto(buf, self._peer)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # datagrams may be lost; the vehicle is not listening yet
        except OSError as e:
            raise BaseDisconnected(f"UDP link {self.url}: send failed ({e})") from None

    def close(self) -> None:
        self._sock.close()


class _TcpLink(_Link):
    def __init__(self, url: str, host: str, port: int, timeout: float) -> None:
        self.url = url
        try:
            self._sock = socket.create_connection((host, port), timeout=max(timeout, 0.1))
        except OSError as e:
            raise BaseError(f"cannot connect to {url}: {e}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(False)

    def read(self, timeout: float) -> bytes:
        try:
            if timeout > 0:
                select.select([self._sock], [], [], timeout)
            data = self._sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as e:
            raise BaseDisconnected(f"TCP link {self.url}: receive failed ({e})") from None
        if not data:
            raise BaseDisconnected(f"TCP link {self.url}: closed by the vehicle")
        return data

    def write(self, buf: bytes) -> None:
        try:
            self._sock.sendall(buf)
        except OSError as e:
            raise BaseDisconnected(f"TCP link {self.url}: send failed ({e})") from None

    def close(self) -> None:
        self._sock.close()


#: Link schemes registered by other packages: ``scheme -> factory(url) -> link`` (a link has ``url``,
#: ``read(timeout)``, ``write(bytes)``, ``close()``). A lockstep run registers ``lockstep://`` here (its
#: simulated datagram link), so the driver opens it through this same function.
LINK_SCHEMES: dict[str, Callable[[str], Any]] = {}


def open_link(url: str, baud: int = 115200, timeout: float = 5.0) -> _Link:
    """Open a link by URL (see the module docstring); ``timeout`` (s) bounds a TCP connect."""
    scheme, sep, rest = url.partition(":")
    if sep and rest.startswith("//") and scheme in LINK_SCHEMES:
        return LINK_SCHEMES[scheme](url)
    if sep and scheme in ("udpin", "udp"):
        return _UdpLink(url, True, *_host_port(rest, url))
    if sep and scheme == "udpout":
        return _UdpLink(url, False, *_host_port(rest, url))
    if sep and scheme == "tcp":
        return _TcpLink(url, *_host_port(rest, url), timeout=timeout)
    if sep and scheme in ("tcpin", "udpbcast", "mcast", "ws", "wss", "wsserver"):
        raise BaseError(
            f"link URL {url!r}: scheme {scheme!r} is not supported "
            "(use udpin:, udpout:, tcp: or a serial port)"
        )
    return _SerialLink(url, baud)


class _LinkFile:
    """What pymavlink's MAVLink object writes to."""

    def __init__(self, link: _Link) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link.write(bytes(buf))


def _shown(value: Any) -> str:
    """A configuration value for an error message: short, and never an int too long to print."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**18:
        return f"an integer of {value.bit_length()} bits"
    try:
        text = repr(value)
    except ValueError:  # holds an int too long to print
        return f"a {type(value).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."


def _said(result: int | None) -> str:
    return "no answer" if result is None else MAV_RESULT_NAMES.get(result, str(result))


# --------------------------------------------------------------------------------------------------
# The base


class MavlinkBase(Base):
    """An ArduPilot Rover (or any MAVLink GROUND_ROVER taking GUIDED velocity + yaw-rate setpoints).

    ``url``: link URL (module docstring); ``baud``: serial speed (bit/s, serial ports only);
    ``limits``: the vehicle's speed/acceleration limits (applied by the driver loop, not here);
    ``signing_key``: 32-byte MAVLink 2 secret key or None; ``telemetry_rate``: Hz asked for each
    telemetry message; ``keepalive_period``: s between setpoints the caller must keep (≤ 0.2);
    ``link_timeout``: s without a vehicle heartbeat after which the link counts as lost;
    ``arm_retry_period``: s between arming attempts; ``ack_timeout``: s to wait for a COMMAND_ACK;
    ``arm_timeout``: s :meth:`connect` waits for "armed in GUIDED" after the telemetry requests (the
    default of its ``arm_timeout``); ``mode_retry_period``: s between two requests for GUIDED while
    the vehicle shows another mode; ``clock``: where time is read (:data:`robot_driver.clock.WALL`);
    ``sensors``: the base configuration's :class:`robot_driver.models.BaseSensors` (its rangefinders
    and OBSTACLE_DISTANCE sectors: the readings :meth:`take_ranges` gives the obstacle guard; None:
    none read); ``sensor_rate``: Hz asked for DISTANCE_SENSOR when there are rangefinders.

    Range sensors (see :func:`decode_distance_sensor`, :func:`decode_obstacle_distance`): DISTANCE_SENSOR
    and OBSTACLE_DISTANCE are taken from any component of the vehicle's system (a companion computer's
    proximity bridge, routed by the autopilot, sends them as its own component), each decoded into
    readings of the configured sensors with their receive time; what is out of range or malformed is
    counted (:attr:`sensor_errors`) and ignored, never read as free.
    """

    def __init__(
        self,
        url: str,
        *,
        baud: int = 115200,
        limits: Limits | None = None,
        signing_key: bytes | None = None,
        system_id: int = VEHICLE_SYSTEM_ID,
        component_id: int = VEHICLE_COMPONENT_ID,
        gcs_system_id: int = GCS_SYSTEM_ID,
        gcs_component_id: int = GCS_COMPONENT_ID,
        telemetry_rate: float = 10.0,
        keepalive_period: float = 0.1,
        link_timeout: float = 3.0,
        arm_retry_period: float = 1.0,
        ack_timeout: float = 1.0,
        arm_timeout: float = 90.0,
        mode_retry_period: float = 1.0,
        name: str = "",
        clock: Clock = WALL,
        sensors: Any = None,
        sensor_rate: float = 20.0,
    ) -> None:
        if not 0.0 < keepalive_period <= 0.2:
            raise BaseError(
                f"keepalive_period must be in (0, 0.2] s (setpoints at >= 5 Hz), got {keepalive_period}"
            )
        if not telemetry_rate > 0.0:
            raise BaseError(f"telemetry_rate must be > 0 Hz, got {telemetry_rate}")
        if signing_key is not None and len(signing_key) != 32:
            raise BaseError(f"signing key must be 32 bytes, got {len(signing_key)}")
        for what, value in (("arm_timeout", arm_timeout), ("mode_retry_period", mode_retry_period),
                            ("sensor_rate", sensor_rate)):
            if not 0.0 < value < math.inf:
                raise BaseError(f"{what} must be a finite number of seconds > 0, got {value!r}")
        self._clock = clock
        self.url = url
        self.baud = int(baud)
        self.limits = limits
        self.name = name
        self.system_id = system_id
        self.component_id = component_id
        self.gcs_system_id = gcs_system_id
        self.gcs_component_id = gcs_component_id
        self.telemetry_rate = float(telemetry_rate)
        self._keepalive = float(keepalive_period)
        self.link_timeout = float(link_timeout)
        self.arm_retry_period = float(arm_retry_period)
        self.ack_timeout = float(ack_timeout)
        self.arm_timeout = float(arm_timeout)
        self.mode_retry_period = float(mode_retry_period)
        self.__key = signing_key  # name-mangled; never part of repr, logs or messages
        self._link: _Link | None = None
        self._mav: Any = None
        self.sensors = sensors
        self.sensor_rate = float(sensor_rate)
        self._sensor_errors = 0  #: sensor values and packets counted and ignored (all connections)
        self.sensor_unused = 0  #: sensor values the guard does not use (other ids, unknown sectors)
        self.sensor_readings = 0  #: readings passed on
        self.sensor_refusals: collections.Counter[str] = collections.Counter()  #: why packets were refused
        self.sensor_requests: dict[str, str] = {}  #: DISTANCE_SENSOR → what the vehicle answered
        self._ranges: list[RangeReading] = []
        self._reset_state()

    def __repr__(self) -> str:
        signing = "on" if self.__key is not None else "off"
        return f"MavlinkBase(url={self.url!r}, baud={self.baud}, system={self.system_id}, signing={signing})"

    @property
    def signing(self) -> bool:
        """True when a signing key is set (outgoing frames signed, unsigned incoming rejected)."""
        return self.__key is not None

    # ---------------------------------------------------------------- configuration

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any] | str | os.PathLike[str],
        port: str | None = None,
        baud: int | None = None,
        clock: Clock = WALL,
    ) -> MavlinkBase:
        """A base from a ``config/bases/*.yaml`` mapping (or a path to one). ``port`` and ``baud``
        override the file's ``url`` and ``baud``. A relative ``signing.key_file`` is relative to the
        configuration file's folder (to the working directory for a mapping)."""
        folder = Path.cwd()
        where = "base configuration"
        if not isinstance(config, Mapping):
            import yaml

            from robot_driver.safe_yaml import load_yaml

            path = Path(config)
            try:
                loaded = load_yaml(path)
            except (OSError, yaml.YAMLError) as e:
                raise BaseError(f"base configuration {path}: cannot read ({e})") from None
            if not isinstance(loaded, Mapping):
                raise BaseError(f"base configuration {path}: expected a mapping at the top level")
            config, folder, where = loaded, path.parent, str(path)
        if config.get("protocol", "mavlink") != "mavlink":
            raise BaseError(f"{where}: protocol is {config.get('protocol')!r}, expected 'mavlink'")
        lim = config.get("limits")
        limits = None
        if lim is not None:
            names = ("max_v", "max_w", "max_acc_v", "max_acc_w")
            try:
                limits = Limits(**{k: float(lim[k]) for k in names})
            except (KeyError, TypeError, ValueError, OverflowError) as e:
                raise BaseError(f"{where}: limits needs {', '.join(names)} (SI units): {e!r}") from None
            if not all(math.isfinite(v) and v > 0 for v in (limits.max_v, limits.max_w, limits.max_acc_v,
                                                              limits.max_acc_w)):
                raise BaseError(f"{where}: limits {', '.join(names)} must be finite and > 0, got {limits}")
        sig = config.get("signing") or {}
        if not isinstance(sig, Mapping):
            raise BaseError(f"{where}: field 'signing' must be a mapping (key_file, key_env), "
                            f"got {_shown(sig)}")
        for name in ("key_file", "key_env"):
            v = sig.get(name)
            if v is not None and (not isinstance(v, str) or "\0" in v):
                raise BaseError(f"{where}: field 'signing.{name}' must be text without NUL, got {_shown(v)}")
        key_file = sig.get("key_file")
        if key_file and not Path(key_file).expanduser().is_absolute():
            key_file = folder / key_file
        key = load_signing_key(key_file, sig.get("key_env"))
        url = port or config.get("url")
        if not url:
            raise BaseError(f"{where}: no link URL (set url: or pass a port)")
        if not isinstance(url, str):
            raise BaseError(f"{where}: field 'url' must be text (a link URL), got {_shown(url)}")
        keys = (
            "system_id",
            "component_id",
            "gcs_system_id",
            "gcs_component_id",
            "telemetry_rate",
            "keepalive_period",
            "link_timeout",
            "arm_retry_period",
            "ack_timeout",
            "arm_timeout",
            "mode_retry_period",
            "sensor_rate",
        )
        opts = {k: config[k] for k in keys if k in config}
        for k, v in opts.items():
            if k.endswith("_id"):
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                    raise BaseError(f"{where}: field {k!r} must be an integer in 0..255, got {_shown(v)}")
            elif isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < math.inf:
                raise BaseError(f"{where}: field {k!r} must be a finite number > 0, got {_shown(v)}")
        baud = baud or config.get("baud", 115200)
        if isinstance(baud, bool) or not isinstance(baud, int) or not 0 < baud <= 100_000_000:
            raise BaseError(f"{where}: field 'baud' must be a positive integer (bit/s), got {_shown(baud)}")
        sensors = None
        if any(k in config for k in ("footprint", "sensors", "guard")):
            from robot_driver.models import ConfigError, parse_sensors

            try:
                sensors = parse_sensors(dict(config), where, "mavlink", limits or Limits(1.0, 1.0, 1.0, 1.0))
            except ConfigError as e:
                raise BaseError(str(e)) from None
        return cls(url, baud=baud, limits=limits, signing_key=key, clock=clock, sensors=sensors, **opts)

    # ---------------------------------------------------------------- state

    def _reset_state(self) -> None:
        self._t0 = self._clock.monotonic()
        self._last_hb_sent = -math.inf
        self._last_vehicle_hb = -math.inf
        self._vehicle_type: int | None = None
        self._autopilot: int | None = None
        self._custom_mode: int | None = None
        self._guided_since = math.inf  # when the heartbeats began to show GUIDED (inf: they do not)
        self._armed = False
        self._engaged = False  # connect() finished: GUIDED + armed by us; from now on the mode is the pilot's
        self._latched: list[str] = []
        self._lost = False
        self._acks: collections.deque[tuple[int, int, float]] = collections.deque(maxlen=64)
        self._texts: collections.deque[tuple[float, str]] = collections.deque(maxlen=20)
        self._reasons: collections.deque[tuple[float, str]] = collections.deque(maxlen=64)
        self._origin: NedOrigin | None = None
        self._lpos: Any = None
        self._att: Any = None
        self._odom: Odometry | None = None
        self._battery_v = math.nan
        self._battery_status_v = math.nan
        self._remaining_sys = math.nan
        self._remaining_bat = math.nan
        self._unhealthy = 0
        self._prearm_health: bool | None = None  # SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK
        self._sys_status_t = -math.inf
        self._ekf_flags: int | None = None
        self._gps_fix: int | None = None
        self._gps_sats: int | None = None
        #: message name → how it was requested and what the vehicle answered
        self.telemetry_requests: dict[str, str] = {}
        self.sensor_requests = {}
        self._ranges = []
        #: EKF_STATUS_REPORT, GPS_RAW_INT → what the vehicle answered (optional: no warning when refused)
        self.state_requests: dict[str, str] = {}
        self.rx_errors = 0  #: frames dropped: junk, bad CRC, bad or missing signature
        self.rx_bytes = 0
        self.rx_frames = 0  #: good frames from the vehicle's autopilot
        self.arm_requests = 0  #: ARM commands sent by the last connect()/resume()
        self.mode_requests = 0  #: GUIDED requests sent by the last connect()/resume()/check_armable()
        self._firmware = ""
        self._info: BaseInfo | None = None
        self._others: set[tuple[int, int]] = set()  # (system, component) of other senders seen

    @property
    def warnings(self) -> list[str]:
        """Things a user should know that do not stop the base: telemetry the vehicle refused to
        stream at the requested interval (then requested by the legacy stream groups)."""
        out = [
            f"{name}: {how}" for name, how in self.telemetry_requests.items() if not how.endswith("ACCEPTED")
        ]
        out += [f"{name}: {how} (the obstacle guard needs it: its rangefinders go stale and block)"
                for name, how in self.sensor_requests.items() if not how.endswith("ACCEPTED")]
        return out

    @property
    def battery_remaining(self) -> float:
        """Battery charge left (%), BATTERY_STATUS (primary battery) preferred over SYS_STATUS; nan if
        unknown."""
        return self._remaining_bat if math.isfinite(self._remaining_bat) else self._remaining_sys

    @property
    def recent_statustext(self) -> list[str]:
        """The vehicle's latest STATUSTEXT messages, oldest first."""
        return [text for _, text in self._texts]

    @property
    def info(self) -> BaseInfo | None:
        """What :meth:`connect` (or :meth:`check_armable`) found, None before."""
        return self._info

    @property
    def keepalive_period(self) -> float:
        return self._keepalive

    def take_ranges(self) -> list[RangeReading]:
        """The DISTANCE_SENSOR / OBSTACLE_DISTANCE readings decoded since the last call (and forget them)."""
        out, self._ranges = self._ranges, []
        return out

    @property
    def sensor_errors(self) -> int:
        """Sensor values and packets counted and ignored (out of range, malformed, wrong orientation)."""
        return self._sensor_errors

    @property
    def odometry(self) -> Odometry | None:
        return self._odom

    @property
    def ned_origin(self) -> NedOrigin | None:
        """The NED position (m) and yaw (rad) where the odometry frame starts."""
        return self._origin

    @property
    def mode(self) -> str:
        """The vehicle's flight mode name ("GUIDED", "HOLD", ...), "" before its first heartbeat."""
        if self._custom_mode is None:
            return ""
        return ROVER_MODES.get(self._custom_mode, f"MODE_{self._custom_mode}")

    @property
    def status(self) -> BaseStatus:
        faults = list(self._latched)
        if self._lost:
            faults.append(
                f"no heartbeat from the vehicle for more than {self.link_timeout:g} s on {self.url}"
            )
        if self._unhealthy:
            names = [n for bit, n in SENSOR_NAMES.items() if self._unhealthy & bit]
            faults.append("unhealthy sensors: " + (", ".join(names) if names else f"0x{self._unhealthy:x}"))
        connected = self._link is not None and not self._lost and self._last_vehicle_hb > -math.inf
        battery = self._battery_status_v if math.isfinite(self._battery_status_v) else self._battery_v
        ready = (
            connected and self._engaged and self._armed and self._custom_mode == GUIDED and not self._latched
        )
        return BaseStatus(
            stamp_ns=self._clock.time_ns(),
            connected=connected,
            battery_v=battery,
            motors_enabled=self._armed,
            mode=self.mode,
            ready=ready,
            faults=tuple(faults),
        )

    def prearm_state(self) -> PrearmState:
        """What the vehicle says about arming now: its mode, the most recent distinct ``Arm:`` /
        ``PreArm:`` reasons, EKF and GPS state, and whether it is armable in GUIDED (known once it has
        shown GUIDED for :data:`PREARM_SETTLE` s and sent a SYS_STATUS since, where the vehicle reports
        MAV_SYS_STATUS_PREARM_CHECK)."""
        now = self._clock.monotonic()
        armable = None
        if (
            not self._armed
            and self._custom_mode == GUIDED
            and self._prearm_health is not None
            and self._sys_status_t >= self._guided_since + PREARM_SETTLE
        ):
            armable = self._prearm_health
        return PrearmState(
            mode=self.mode,
            armed=self._armed,
            armable=armable,
            # once its checks pass, what it said before is resolved
            reasons=() if armable else tuple(recent_reasons(self._reasons, now)),
            ekf=ekf_summary(self._ekf_flags),
            gps=gps_summary(self._gps_fix, self._gps_sats),
            prearm_check=self._prearm_health,
        )

    # ---------------------------------------------------------------- link plumbing

    def _open(self, timeout: float) -> None:
        self._link = open_link(self.url, self.baud, timeout)
        mav = mavlink2.MAVLink(
            _LinkFile(self._link), srcSystem=self.gcs_system_id, srcComponent=self.gcs_component_id
        )
        mav.robust_parsing = True
        if self.__key is not None:
            mav.signing.secret_key = self.__key
            mav.signing.sign_outgoing = True
            mav.signing.allow_unsigned_callback = None  # unsigned / badly signed frames are rejected
            mav.signing.link_id = 0
            # 10 us units since 2015-01-01 (MAVLink signing epoch)
            mav.signing.timestamp = int((max(self._clock.time_ns() / 1e9, 1420070400) - 1420070400) * 100_000)
            mav.check_signature = types.MethodType(check_signature_first, mav)
        self._mav = mav

    def _require_link(self) -> Any:
        if self._link is None or self._mav is None:
            raise BaseError(f"MAVLink base {self.url}: not connected")
        return self._mav

    def _now_ms(self) -> int:
        return int((self._clock.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _heartbeat_if_due(self) -> None:
        now = self._clock.monotonic()
        if now - self._last_hb_sent >= HEARTBEAT_PERIOD:
            self._last_hb_sent = now
            self._mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def _command(self, command: int, *params: float, confirmation: int = 0) -> float:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sent = self._clock.monotonic()
        self._require_link().command_long_send(self.system_id, self.component_id, command, confirmation, *p)
        return sent

    def _pump(self, timeout: float) -> bool:
        """Read and handle what arrives for ``timeout`` s (at least what is already buffered), sending
        heartbeats when due. True if new odometry arrived."""
        mav = self._require_link()
        link = self._link
        assert link is not None
        end = self._clock.monotonic() + max(0.0, timeout)
        new = False
        while True:
            self._heartbeat_if_due()
            remaining = end - self._clock.monotonic()
            if remaining <= 0:
                for _ in range(256):  # drain what is already there, bounded
                    data = link.read(0.0)
                    if not data:
                        break
                    new |= self._feed(mav, data)
                break
            next_hb = self._last_hb_sent + HEARTBEAT_PERIOD - self._clock.monotonic()
            data = link.read(min(remaining, max(0.0, next_hb)))
            if data:
                new |= self._feed(mav, data)
        self._check_link()
        return new

    def _feed(self, mav: Any, data: bytes) -> bool:
        self.rx_bytes += len(data)
        new = False
        msg = mav.parse_char(data)
        while msg is not None:
            new |= self._handle(msg)
            msg = mav.parse_char(b"")
        return new

    def _check_link(self) -> None:
        silent = self._clock.monotonic() - self._last_vehicle_hb
        if self._last_vehicle_hb > -math.inf and silent > self.link_timeout:
            if not self._lost:
                log.warning("MAVLink %s: no vehicle heartbeat for %.1f s", self.url, silent)
            self._lost = True

    # ---------------------------------------------------------------- message handling

    def _handle(self, msg: Any) -> bool:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.rx_errors += 1
            return False
        if msg.get_srcSystem() != self.system_id or msg.get_srcComponent() != self.component_id:
            if mtype in SENSOR_MESSAGES and msg.get_srcSystem() == self.system_id:
                self._on_sensor(msg, mtype)  # another component of the vehicle (a proximity bridge)
                return False
            if len(self._others) < 16:
                self._others.add((msg.get_srcSystem(), msg.get_srcComponent()))
            return False
        self.rx_frames += 1
        confirm = getattr(self._link, "confirm_peer", None)
        if confirm is not None:
            confirm()
        now = self._clock.monotonic()
        if mtype == "HEARTBEAT":
            if msg.autopilot != MAV_AUTOPILOT_INVALID:
                self._on_heartbeat(msg)
        elif mtype == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.gcs_system_id):
                self._acks.append((msg.command, msg.result, now))
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            text = text.rstrip("\x00")
            self._texts.append((now, text))
            reason = arm_reason(text)
            if reason is not None:
                self._reasons.append((now, reason))
        elif mtype == "LOCAL_POSITION_NED":
            if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.vx, msg.vy)):
                self.rx_errors += 1  # a broken estimate is not odometry
                return False
            self._lpos = msg
            return self._update_odometry()
        elif mtype == "ATTITUDE":
            if not (math.isfinite(msg.yaw) and math.isfinite(msg.yawspeed)):
                self.rx_errors += 1
                return False
            self._att = msg
            return self._update_odometry()
        elif mtype == "SYS_STATUS":
            if msg.voltage_battery != UINT16_UNKNOWN:
                self._battery_v = msg.voltage_battery / 1000.0
            if msg.battery_remaining >= 0:
                self._remaining_sys = float(msg.battery_remaining)
            watched = msg.onboard_control_sensors_present & msg.onboard_control_sensors_enabled
            self._unhealthy = watched & ~msg.onboard_control_sensors_health & ~MAV_SYS_STATUS_PREARM_CHECK
            if watched & MAV_SYS_STATUS_PREARM_CHECK:
                self._prearm_health = bool(msg.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)
            self._sys_status_t = now
        elif mtype == "EKF_STATUS_REPORT":
            self._ekf_flags = int(msg.flags)
        elif mtype == "GPS_RAW_INT":
            self._gps_fix = int(msg.fix_type)
            self._gps_sats = int(msg.satellites_visible)
        elif mtype == "BATTERY_STATUS":
            if msg.id == 0:
                cells = [c for c in msg.voltages if c != UINT16_UNKNOWN]
                ext = getattr(msg, "voltages_ext", None) or []
                cells += [c for c in ext if c not in (0, UINT16_UNKNOWN)]
                if cells:
                    self._battery_status_v = sum(cells) / 1000.0
                if msg.battery_remaining >= 0:
                    self._remaining_bat = float(msg.battery_remaining)
        elif mtype in SENSOR_MESSAGES:
            self._on_sensor(msg, mtype)
        elif mtype == "AUTOPILOT_VERSION":
            v = msg.flight_sw_version
            git = bytes(msg.flight_custom_version).rstrip(b"\x00").decode("ascii", "replace")
            self._firmware = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}" + (
                f" ({git})" if git else ""
            )
        return False

    def _on_heartbeat(self, msg: Any) -> None:
        now = self._clock.monotonic()
        self._last_vehicle_hb = now
        if self._lost:
            log.info("MAVLink %s: vehicle heartbeat back", self.url)
        self._lost = False
        self._vehicle_type = msg.type
        self._autopilot = msg.autopilot
        if msg.custom_mode != GUIDED:
            self._guided_since = math.inf
        elif self._custom_mode != GUIDED:
            self._guided_since = now
        self._custom_mode = msg.custom_mode
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if self._engaged:
            left = any(f.startswith("vehicle left GUIDED") for f in self._latched)
            if msg.custom_mode != GUIDED and not left:
                state = "armed" if armed else "disarmed"
                text = (
                    f"vehicle left GUIDED while {state}: now {self.mode} (the pilot's switch or a "
                    f"failsafe); setpoints stopped, not taking it back{self._said_lately(now)}"
                )
                log.warning("MAVLink %s: %s", self.url, text)
                self._latched.append(text)
            if self._armed and not armed and not any(f.startswith("vehicle disarmed") for f in self._latched):
                log.warning("MAVLink %s: vehicle disarmed", self.url)
                self._latched.append(f"vehicle disarmed{self._said_lately(now)}")
        self._armed = armed

    def _on_sensor(self, msg: Any, mtype: str) -> None:
        """A DISTANCE_SENSOR or OBSTACLE_DISTANCE: its readings for the guard, its errors counted."""
        if self.sensors is None:
            return
        try:
            if mtype == "DISTANCE_SENSOR":
                d = decode_distance_sensor(self.sensors, msg.id, msg.orientation, msg.min_distance,
                                           msg.max_distance, msg.current_distance, msg.covariance,
                                           getattr(msg, "signal_quality", 0))
            else:
                yaw = None if self._att is None else float(self._att.yaw)
                d = decode_obstacle_distance(
                    self.sensors, list(msg.distances), msg.min_distance, msg.max_distance, msg.increment,
                    getattr(msg, "increment_f", 0.0), getattr(msg, "angle_offset", 0.0),
                    getattr(msg, "frame", 0), yaw)
        except (TypeError, ValueError, OverflowError) as e:  # a field of the wrong kind: counted, ignored
            d = SensorDecode(errors=1, reason=f"{mtype}: {e}")
        self._sensor_errors += d.errors
        self.sensor_unused += d.unused
        if d.reason:
            if not self.sensor_refusals[d.reason]:
                log.warning("MAVLink %s: %s: ignored (counted)", self.url, d.reason)
            self.sensor_refusals[d.reason] += 1
            if len(self.sensor_refusals) > 32:  # a flood of distinct reasons: keep the most frequent
                self.sensor_refusals = collections.Counter(dict(self.sensor_refusals.most_common(16)))
        if d.readings:
            mono, ns = self._clock.monotonic(), self._clock.time_ns()
            self._ranges.extend(RangeReading(k, r, mono, ns) for k, r in d.readings)
            self.sensor_readings += len(d.readings)
            del self._ranges[:-1024]  # nobody reading: keep the newest

    def _said_lately(self, now: float, within: float = 1.0) -> str:
        """``; vehicle said: '...'`` for its latest text of the last ``within`` s that is not about
        arming (a failsafe announces itself just before it switches the mode), else ""."""
        for t, text in reversed(self._texts):
            if now - t > within:
                break
            if arm_reason(text) is None and not text.startswith("Throttle "):
                return f"; vehicle said: {text!r}"
        return ""

    def _update_odometry(self) -> bool:
        lp, at = self._lpos, self._att
        if lp is None or at is None:
            return False
        if self._origin is None:
            self._origin = NedOrigin(lp.x, lp.y, at.yaw)
        x, y, th, v, w = ned_to_odometry(self._origin, lp.x, lp.y, at.yaw, lp.vx, lp.vy, at.yawspeed)
        self._odom = Odometry(stamp_ns=self._clock.time_ns(), x=x, y=y, theta=th, v=v, w=w)
        return True

    # ---------------------------------------------------------------- waits

    def _answer(self, command: int, since: float) -> tuple[int, float] | None:
        """The first final COMMAND_ACK (result, time) for ``command`` received at or after ``since``."""
        for cmd, result, t in self._acks:
            if cmd == command and t >= since and result != MAV_RESULT_IN_PROGRESS:
                return result, t
        return None

    def _wait_ack(self, command: int, since: float, timeout: float) -> int | None:
        """The first final COMMAND_ACK result for ``command`` received after ``since``, or None."""
        end = self._clock.monotonic() + timeout
        while True:
            answer = self._answer(command, since)
            if answer is not None:
                return answer[0]
            remaining = end - self._clock.monotonic()
            if remaining <= 0:
                return None
            self._pump(min(remaining, 0.02))

    def _wait_until(self, predicate: Any, timeout: float) -> bool:
        end = self._clock.monotonic() + timeout
        while not predicate():
            remaining = end - self._clock.monotonic()
            if remaining <= 0:
                return False
            self._pump(min(remaining, 0.02))
        return True

    def _left(self, deadline: float) -> float:
        return max(0.0, deadline - self._clock.monotonic())

    def _last_text(self) -> str:
        return f"; vehicle said: {self._texts[-1][1]!r}" if self._texts else ""

    def _open_link(self, timeout: float, on_progress: ProgressCallback | None):
        """The first phase of :meth:`connect` and :meth:`probe`: a fresh state and the link open.
        Returns (start time, deadline, the progress reporter)."""
        self.close()
        self._reset_state()
        t0 = self._clock.monotonic()
        report = self._reporter(t0, on_progress)
        report("link", t0, timeout, self.url)
        self._open(timeout)
        return t0, t0 + timeout, report

    def _identify(self, t0: float, deadline: float, timeout: float, report: Callable[..., None]) -> None:
        """The next phases: the vehicle's heartbeat, then its telemetry streams and version."""
        self._find_vehicle(deadline)
        report("vehicle found", t0, timeout, self._found_line())
        self._request_telemetry(deadline)
        self._request_version(deadline)
        report("telemetry", t0, timeout, self._telemetry_line())

    def _reporter(self, t0: float, on_progress: ProgressCallback | None) -> Callable[..., None]:
        """report(phase, budget_start, budget, detail="") → one ConnectProgress to ``on_progress``."""

        def report(phase: str, since: float, budget: float, detail: str = "") -> None:
            if on_progress is None:
                return
            now = self._clock.monotonic()
            on_progress(ConnectProgress(phase, now - t0, now - since, budget, detail))

        return report

    # ---------------------------------------------------------------- Base

    def connect(
        self,
        timeout: float = 10.0,
        *,
        arm_timeout: float | None = None,
        on_progress: ProgressCallback | None = None,
    ) -> BaseInfo:
        """Open the link, find the vehicle, request telemetry (within ``timeout`` s), then hold GUIDED
        and arm in it (within ``arm_timeout`` s, default :attr:`arm_timeout`): the phases of
        :data:`CONNECT_PHASES`, each reported to ``on_progress`` (a :class:`ConnectProgress`; during the
        pre-arm wait also once a second). Raises BaseError naming the link and the phase that failed;
        a timeout in the pre-arm wait names the vehicle's reasons (:class:`PrearmState`). An exception
        raised by ``on_progress`` ends the attempt (the vehicle is left disarmed, the link closed)."""
        budget = self.arm_timeout if arm_timeout is None else float(arm_timeout)
        if not 0.0 < budget < math.inf:
            raise BaseError(f"arm_timeout must be a finite number of seconds > 0, got {arm_timeout!r}")
        t0, deadline, report = self._open_link(timeout, on_progress)
        try:
            self._identify(t0, deadline, timeout, report)
            if self._armed and self._custom_mode != GUIDED:
                raise BaseError(
                    f"MAVLink vehicle on {self.url} is armed in {self.mode}: someone else is driving it; "
                    "disarm it (or switch it to GUIDED) first"
                )
            self._arm_in_guided(budget, report)
            self._engaged = True
            self.send_velocity(0.0, 0.0)
            report("armed", t0, timeout, f"{self.mode}, armed")
        except BaseException:
            self._abandon()
            raise
        assert self._info is not None
        i = self._info
        self._info = BaseInfo(i.protocol, i.name, i.robot_class, i.subclass, self._firmware)
        return self._info

    def _abandon(self) -> None:
        """A connect that did not finish: never leave the vehicle armed by us (one armed by someone else
        is left as it is), close. (A resume that did not finish disarms after its ARM itself.)"""
        self._engaged = False
        if self._link is not None and self._armed and self.arm_requests and not self._lost:
            try:
                self._disarm(force=False)
            except BaseError:
                pass
        self._close_link()

    def _found_line(self) -> str:
        i = self._info
        who = f"{i.robot_class} {i.subclass}" if i is not None else "vehicle"
        return f"{who} system {self.system_id}, {self.mode or '?'}, {'armed' if self._armed else 'disarmed'}"

    def _telemetry_line(self) -> str:
        refused = [name for name, how in self.telemetry_requests.items() if not how.endswith("ACCEPTED")]
        text = f"{len(self.telemetry_requests) - len(refused)} of {len(self.telemetry_requests)} streams set"
        if refused:
            text += f"; {', '.join(refused)} by the legacy stream groups"
        missing = [name for name, how in self.state_requests.items() if not how.endswith("ACCEPTED")]
        if missing:
            text += f"; not offered: {', '.join(missing)}"
        return text

    def _find_vehicle(self, deadline: float) -> None:
        if not self._wait_until(lambda: self._last_vehicle_hb > -math.inf, self._left(deadline)):
            if self.rx_frames:
                what = (
                    f"{self.rx_frames} MAVLink frames from system {self.system_id} component "
                    f"{self.component_id}, but no autopilot heartbeat"
                )
            elif self._others:
                seen = ", ".join(f"{s}/{c}" for s, c in sorted(self._others))
                what = (
                    f"MAVLink frames only from other systems/components ({seen}), none from "
                    f"{self.system_id}/{self.component_id} (wrong system_id?)"
                )
            elif self.rx_errors:
                hint = (
                    " (unsigned, or signed with another key?)"
                    if self.__key is not None
                    else " (wrong baud rate, or another protocol?)"
                )
                what = f"{self.rx_bytes} bytes that are not valid MAVLink frames{hint}"
            elif self.rx_bytes:
                what = f"{self.rx_bytes} bytes but no complete MAVLink frame"
            else:
                what = "nothing (is the vehicle on, the link URL right?)"
            raise BaseError(f"no MAVLink vehicle heartbeat on {self.url}: received {what}")
        t = self._vehicle_type
        if t != MAV_TYPE_GROUND_ROVER:
            raise BaseError(
                f"MAVLink system {self.system_id} on {self.url} is {_enum_name('MAV_TYPE', t)}, "
                "not a GROUND_ROVER: refusing to drive it"
            )
        self._info = BaseInfo(
            protocol="mavlink",
            name=self.name or f"sys{self.system_id}",
            robot_class=_enum_name("MAV_TYPE", t),
            subclass=_enum_name("MAV_AUTOPILOT", self._autopilot),
        )

    def _set_interval(self, msg_id: int, rate: float, deadline: float) -> int | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (two tries): the vehicle's answer, None if unanswered."""
        result = None
        for attempt in range(2):
            budget = min(self.ack_timeout, self._left(deadline))
            if budget <= 0:
                break
            sent = self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate, confirmation=attempt)
            result = self._wait_ack(MAV_CMD_SET_MESSAGE_INTERVAL, sent, budget)
            if result is not None:
                break
        return result

    def _request_telemetry(self, deadline: float) -> None:
        for name, (msg_id, stream) in TELEMETRY.items():
            result = self._set_interval(msg_id, self.telemetry_rate, deadline)
            if result == MAV_RESULT_ACCEPTED:
                self.telemetry_requests[name] = f"SET_MESSAGE_INTERVAL {self.telemetry_rate:g} Hz: ACCEPTED"
                continue
            rate = max(1, round(self.telemetry_rate))
            self._mav.request_data_stream_send(self.system_id, self.component_id, stream, rate, 1)
            self.telemetry_requests[name] = (
                f"SET_MESSAGE_INTERVAL: {_said(result)}; REQUEST_DATA_STREAM {stream} at {rate} Hz"
            )
            log.info(
                "MAVLink %s: SET_MESSAGE_INTERVAL(%s) %s, falling back to REQUEST_DATA_STREAM %d",
                self.url,
                name,
                _said(result),
                stream,
            )
        for name, msg_id in STATE_TELEMETRY.items():
            result = self._set_interval(msg_id, STATE_TELEMETRY_RATE, deadline)
            self.state_requests[name] = f"SET_MESSAGE_INTERVAL {STATE_TELEMETRY_RATE:g} Hz: {_said(result)}"
        if self.sensors is not None and getattr(self.sensors, "rangefinder_index", None):
            # the guard's rangefinders (OBSTACLE_DISTANCE comes from a proximity bridge at its own rate)
            result = self._set_interval(MSG_DISTANCE_SENSOR, self.sensor_rate, deadline)
            self.sensor_requests["DISTANCE_SENSOR"] = (
                f"SET_MESSAGE_INTERVAL {self.sensor_rate:g} Hz: {_said(result)}")

    def _request_version(self, deadline: float) -> None:
        """AUTOPILOT_VERSION for BaseInfo.firmware, if the vehicle offers it (short, never fatal)."""
        budget = min(0.3, self._left(deadline))
        if budget <= 0:
            return
        sent = self._command(MAV_CMD_REQUEST_MESSAGE, MSG_AUTOPILOT_VERSION)

        def done() -> bool:
            refused = any(
                c == MAV_CMD_REQUEST_MESSAGE and t >= sent and r not in (0, 5) for c, r, t in self._acks
            )
            return bool(self._firmware) or refused

        self._wait_until(done, budget)

    def _fresh_guided(self) -> bool:
        """Read what has already arrived, then: still GUIDED and disarmed? (An ARM decided on a heartbeat
        that a newer one in the socket contradicts would reach a vehicle in another mode.)"""
        self._pump(0.0)
        return self._custom_mode == GUIDED and not self._armed

    def _arm_in_guided(self, budget: float, report: Callable[..., None]) -> None:
        """Hold GUIDED and arm in it within ``budget`` s (the loop around :func:`arming_action`)."""
        start = self._clock.monotonic()
        deadline = start + budget
        last_mode = last_arm = last_disarm = -math.inf
        mode_answered_for = arm_answered_for = -math.inf
        refusals = 0  # consecutive DENIED / UNSUPPORTED answers to GUIDED
        refused = 0  # ARM answers other than ACCEPTED
        last_mode_answer: int | None = None
        last_arm_answer: int | None = None
        we_sent_arm = False
        phase = ""
        next_report = start
        while True:
            now = self._clock.monotonic()
            answer = self._answer(MAV_CMD_DO_SET_MODE, last_mode) if last_mode > -math.inf else None
            if answer is not None and mode_answered_for != last_mode:
                mode_answered_for = last_mode
                last_mode_answer = answer[0]
                definitive = answer[0] in (MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED)
                refusals = refusals + 1 if definitive and self._custom_mode != INITIALISING else 0
                if refusals >= MODE_REFUSALS_FATAL:
                    raise BaseError(
                        f"MAVLink vehicle on {self.url} refuses GUIDED: answered {_said(answer[0])} "
                        f"{refusals} times in a row (now {self.mode}){self._last_text()}"
                    )
            arm = self._answer(MAV_CMD_COMPONENT_ARM_DISARM, last_arm) if last_arm > -math.inf else None
            if arm is not None and arm_answered_for != last_arm:
                arm_answered_for = last_arm
                last_arm_answer = arm[0]
                if arm[0] != MAV_RESULT_ACCEPTED:
                    refused += 1
                    log.info("MAVLink %s: arming refused (%s)%s", self.url, _said(arm[0]), self._last_text())
                else:  # a heartbeat now rather than within a second shows it armed (and its mode)
                    self._command(MAV_CMD_REQUEST_MESSAGE, MSG_HEARTBEAT)
            action = arming_action(
                ArmView(
                    now=now,
                    mode=self._custom_mode,
                    armed=self._armed,
                    last_mode_request=last_mode,
                    last_arm_request=last_arm,
                    arm_answer=None if arm is None else arm[0],
                    arm_answer_time=-math.inf if arm is None else arm[1],
                    last_disarm_request=last_disarm,
                    we_sent_arm=we_sent_arm,
                    armable=self.prearm_state().armable is True,
                    mode_retry_period=self.mode_retry_period,
                    arm_retry_period=self.arm_retry_period,
                    ack_timeout=self.ack_timeout,
                )
            )
            if action == "done":
                return
            current = "pre-arm wait" if self._custom_mode == GUIDED and not self._armed else "mode GUIDED"
            if current != phase or now >= next_report:
                phase, next_report = current, now + 1.0
                report(current, start, budget, self.prearm_state().summary())
            if now >= deadline:
                raise BaseError(self._not_armed(budget, refused, last_arm_answer, last_mode_answer))
            if action == "foreign":
                raise BaseError(
                    f"MAVLink vehicle on {self.url} was armed in {self.mode} by someone else while the "
                    "driver waited to arm it in GUIDED: not taking it over"
                )
            if action == "set_mode":
                last_mode = self._command(
                    MAV_CMD_DO_SET_MODE,
                    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    GUIDED,
                    confirmation=min(self.mode_requests, 255),
                )
                self.mode_requests += 1
            elif action == "arm" and not self._fresh_guided():
                continue  # what arrived meanwhile says another mode (the boot's reset): decide again
            elif action == "arm":
                last_arm = self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0, confirmation=min(refused, 255))
                self.arm_requests += 1
                we_sent_arm = True
            elif action == "disarm":
                log.warning("MAVLink %s: armed in %s, not GUIDED: disarming it", self.url, self.mode)
                last_disarm = self._command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
            self._pump(min(0.02, self._left(deadline)))

    def _not_armed(self, budget: float, refused: int, arm_answer: int | None, mode_answer: int | None) -> str:
        """The pre-arm timeout's message: what the vehicle said it waits for, never just its last text."""
        st = self.prearm_state()
        if self.arm_requests:
            tried = (
                f"{self.arm_requests} arming attempts, refused {refused} times "
                f"(last answer {_said(arm_answer)})"
            )
        else:
            tried = "no arming attempt: it never stayed in GUIDED"
        head = (
            f"MAVLink vehicle on {self.url} not armed in GUIDED within {budget:g} s of pre-arm wait: "
            f"{tried}; "
            f"{self.mode_requests} requests for GUIDED (last answer {_said(mode_answer)}), now "
            f"{self.mode or 'no heartbeat'}, {'armed' if self._armed else 'disarmed'}"
        )
        if st.reasons:
            said = "vehicle says: " + "; ".join(st.reasons)
        else:
            said = "no Arm:/PreArm: reason from the vehicle" + (
                f" (last text {self._texts[-1][1]!r})" if self._texts else ""
            )
        if st.prearm_check is False:
            said += " (pre-arm checks failing)"
        return (
            f"{head}; {said}; EKF: {st.ekf}; GPS: {st.gps} (a vehicle just switched on may need a minute: "
            "raise arm_timeout in the base file or --arm-timeout)"
        )

    def check_armable(
        self,
        timeout: float = 10.0,
        *,
        wait: float = 0.0,
        on_progress: ProgressCallback | None = None,
    ) -> PrearmState:
        """Whether the vehicle is armable in GUIDED now, and why not, without arming it: the link phases
        of :meth:`connect` (within ``timeout`` s), then GUIDED (held as :meth:`connect` does) and
        MAV_CMD_RUN_PREARM_CHECKS (the vehicle answers with ``PreArm:`` texts) while watching
        SYS_STATUS's pre-arm health bit, EKF_STATUS_REPORT and GPS_RAW_INT, for :data:`PROBE_PERIOD` s
        or, with ``wait`` > 0, until it is armable or ``wait`` s have passed. The vehicle is put back
        in the mode it was found in (unless it was still INITIALISING) and never armed; an armed vehicle
        is only looked at. The link stays open (:attr:`status`, :attr:`odometry`, :attr:`info`):
        :meth:`close` it."""
        t0, deadline, report = self._open_link(timeout, on_progress)
        try:
            self._identify(t0, deadline, timeout, report)
            i = self._info
            assert i is not None
            self._info = BaseInfo(i.protocol, i.name, i.robot_class, i.subclass, self._firmware)
            if self._armed:
                return self.prearm_state()
            found = self._custom_mode
            state = self._probe(max(PROBE_PERIOD, wait), wait > 0, report)
            if (
                found is not None
                and found not in (GUIDED, INITIALISING)
                and found in ROVER_MODES
                and self._custom_mode == GUIDED
                and not self._armed
            ):
                sent = self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, found)
                self._wait_ack(MAV_CMD_DO_SET_MODE, sent, self.ack_timeout)
            return state
        except BaseException:
            self._abandon()
            raise

    def _probe(self, budget: float, until_armable: bool, report: Callable[..., None]) -> PrearmState:
        start = self._clock.monotonic()
        end = start + budget
        last_mode = last_run = -math.inf
        armable_since = math.inf
        phase = ""
        next_report = start
        while True:
            now = self._clock.monotonic()
            st = self.prearm_state()
            if self._armed:
                return st  # someone armed it meanwhile: nothing more to learn here
            armable_since = min(armable_since, now) if st.armable else math.inf
            if self._custom_mode != GUIDED:
                if now - last_mode >= self.mode_retry_period:
                    last_mode = self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
                    self.mode_requests += 1
            elif now - self._guided_since >= 0.2 and now - last_run >= PROBE_RUN_PERIOD:
                last_run = self._command(MAV_CMD_RUN_PREARM_CHECKS)
            heard = now - last_run >= 0.5  # the texts of the last RUN_PREARM_CHECKS are in
            # armable: one more EKF / GPS report, so that what is printed is of the same moment
            if st.armable is True and heard and now - armable_since >= 1.2 / STATE_TELEMETRY_RATE:
                report("pre-arm wait", start, budget, st.summary())
                return st
            if st.armable is False and heard and not until_armable:
                return st
            if now >= end:
                return st
            current = "pre-arm wait" if self._custom_mode == GUIDED else "mode GUIDED"
            if current != phase or now >= next_report:
                phase, next_report = current, now + 1.0
                report(current, start, budget, st.summary())
            self._pump(min(0.02, max(0.0, end - now)))

    def send_velocity(self, u1: float, u2: float) -> None:
        """Send one setpoint (u1 m/s forward, u2 rad/s CCW) and a heartbeat when due. No setpoint at all
        unless the latest heartbeat shows GUIDED; while the base is not ready (disarmed, e-stopped,
        back in GUIDED after leaving it, link lost) the setpoint sent is zero."""
        fields = setpoint_fields(u1, u2)
        mav = self._require_link()
        self._heartbeat_if_due()
        if self._custom_mode != GUIDED:
            return  # never command a vehicle in another mode: the pilot's or a failsafe's
        if not self.status.ready:
            fields = setpoint_fields(0.0, 0.0)
        mav.set_position_target_local_ned_send(
            self._now_ms(),
            self.system_id,
            self.component_id,
            fields["coordinate_frame"],
            fields["type_mask"],
            0.0,
            0.0,
            0.0,
            fields["vx"],
            fields["vy"],
            fields["vz"],
            0.0,
            0.0,
            0.0,
            0.0,
            fields["yaw_rate"],
        )

    def poll(self, timeout: float = 0.0) -> bool:
        """Handle what the vehicle sent for up to ``timeout`` s. Raises BaseDisconnected when the link
        failed or the vehicle's heartbeat has been missing for ``link_timeout`` s."""
        new = self._pump(timeout)
        if self._lost:
            raise BaseDisconnected(
                f"MAVLink vehicle on {self.url}: no heartbeat for more than {self.link_timeout:g} s"
            )
        return new

    def stop(self) -> None:
        """Zero velocity now (a normal stop: the vehicle stays armed in GUIDED)."""
        self.send_velocity(0.0, 0.0)

    def estop(self) -> None:
        """Zero setpoint and a forced disarm (waits up to two ACK timeouts); latched until resume()."""
        self._require_link()
        if "e-stop: disarmed" not in self._latched:
            self._latched.append("e-stop: disarmed")
        log.warning("MAVLink %s: e-stop, disarming", self.url)
        self._disarm(force=True)

    def _disarm(self, force: bool) -> bool:
        try:
            self.send_velocity(0.0, 0.0)
            for attempt in range(2):
                magic = FORCE_ARM_DISARM_MAGIC if force else 0.0
                sent = self._command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, magic, confirmation=attempt)
                result = self._wait_ack(MAV_CMD_COMPONENT_ARM_DISARM, sent, self.ack_timeout)
                if result == MAV_RESULT_ACCEPTED:
                    self._armed = False
                    return True
                if result is not None:
                    force = True  # refused: insist
            log.warning("MAVLink %s: disarm not acknowledged%s", self.url, self._last_text())
            return False
        except BaseDisconnected:
            return False

    def resume(self, timeout: float = 10.0, *, on_progress: ProgressCallback | None = None) -> None:
        """After a latched fault (left GUIDED, disarmed, e-stop): clear it, set GUIDED while disarmed and
        arm again within ``timeout`` s — an explicit decision of the caller, never automatic."""
        self._require_link()
        t0 = self._clock.monotonic()
        deadline = t0 + timeout
        self._engaged = False
        self._latched.clear()
        self.arm_requests = self.mode_requests = 0
        since = self._clock.monotonic()
        if not self._wait_until(lambda: self._last_vehicle_hb >= since, min(2.0, self._left(deadline))):
            raise BaseError(f"MAVLink vehicle on {self.url}: no heartbeat, cannot resume")
        if self._armed and self._custom_mode != GUIDED:
            self._disarm(force=False)
        try:
            self._arm_in_guided(max(self._left(deadline), 1e-3), self._reporter(t0, on_progress))
        except BaseError as exc:
            # an ARM that went out may still be acted on after the wait gave up: disarm after it (the
            # vehicle handles its commands in order), so a resume that failed never leaves it armed by us
            if self.arm_requests and self._link is not None and not self._lost:
                try:
                    self._disarm(force=False)  # it warns itself when the disarm is not acknowledged
                except BaseError:
                    pass
            self._latched.append(f"resume failed: {exc}")
            raise
        self._engaged = True
        self.send_velocity(0.0, 0.0)

    def close(self) -> None:
        """Zero setpoint, disarm if armed in GUIDED, close the link. Safe twice and after a lost link
        (then the disarm is sent once without waiting for an answer). A vehicle that has left GUIDED is
        the pilot's or a failsafe's: it is left armed in its mode (a disarm would take it from the
        pilot); :meth:`estop` disarms whatever the mode. Only a vehicle this base drove (a finished
        :meth:`connect` or :meth:`resume`) or asked to arm is disarmed: one that :meth:`check_armable`
        found armed is someone else's and is left as it is."""
        if self._link is None:
            return
        in_charge = self._engaged or self.arm_requests > 0
        self._engaged = False  # our own disarm is not a fault
        try:
            if not in_charge:
                if self._armed:
                    log.info("MAVLink %s: closing; the vehicle is armed in %s by someone else: left as it is",
                             self.url, self.mode)
            elif self._armed and not self._lost and self._custom_mode != GUIDED:
                log.warning("MAVLink %s: closing; the vehicle is armed in %s, not GUIDED: left to whoever "
                            "switched it (not disarmed)", self.url, self.mode)
            elif self._armed and not self._lost:
                self._disarm(force=False)
            elif self._armed:
                try:
                    self._command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
                except BaseError:
                    pass
        finally:
            self._close_link()

    def _close_link(self) -> None:
        if self._link is not None:
            self._link.close()
        self._link = None
        self._mav = None
        self._engaged = False


def _enum_name(enum: str, value: int | None) -> str:
    entry = mavlink2.enums.get(enum, {}).get(value) if value is not None else None
    if entry is None:
        return f"{enum}({value})"
    return entry.name.removeprefix(enum + "_")
