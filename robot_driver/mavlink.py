"""A MAVLink 2 ground vehicle (ArduPilot Rover) as a :class:`~robot_driver.base.Base`.

The driver is a ground station (system 255, component 190) talking to the vehicle's autopilot
(system 1, component 1, type GROUND_ROVER) with pymavlink's MAVLink 2 codec over a link of its own:

``udpout:HOST:PORT``  send to the vehicle's UDP port (the driver speaks first);
``udpin:HOST:PORT``   listen (``udp:`` is the same); replies go to the last sender;
``tcp:HOST:PORT``     TCP client (ArduPilot SITL listens on 5760);
anything else        a serial port through pyserial's ``serial_for_url`` (``/dev/ttyUSB0``, a
                     pseudo-terminal, ``socket://host:port``, ``rfc2217://...``) at ``baud``.

Connection sequence (:meth:`MavlinkBase.connect`): heartbeat at 1 Hz from the loop that owns the
link (no thread: when the owner stops polling, the heartbeats stop and the vehicle's GCS failsafe can
act), wait for the autopilot's heartbeat (source component 1, autopilot != INVALID), ask for
LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS and BATTERY_STATUS with MAV_CMD_SET_MESSAGE_INTERVAL
(DENIED / unsupported / unanswered → the legacy REQUEST_DATA_STREAM of that message's group), set
GUIDED (custom mode 15) while still disarmed, arm with retries until accepted (every refusal's
STATUSTEXT goes into the error if ``timeout`` runs out). A vehicle that is already armed in another
mode is someone else's: connect refuses it rather than switching it to GUIDED.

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

Leaving GUIDED (a failsafe switching to HOLD, the pilot taking over) or being disarmed by someone
else is reported in :attr:`MavlinkBase.status` (``ready=False`` and a fault text) and latched; the
driver does not try to win the vehicle back, and from then on sends only zero setpoints until
:meth:`MavlinkBase.resume` is called. :meth:`stop` is a zero setpoint (the vehicle stays armed in
GUIDED, ready for the next command); :meth:`estop` force-disarms (latched); :meth:`close` sends zero,
disarms and closes the link.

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
import time
import types
from collections.abc import Mapping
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
)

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

HEARTBEAT_PERIOD = 1.0  # s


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
            if timeout > 0 and not self._port.in_waiting:
                time.sleep(min(timeout, 0.005))
            n = self._port.in_waiting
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


def open_link(url: str, baud: int = 115200, timeout: float = 5.0) -> _Link:
    """Open a link by URL (see the module docstring); ``timeout`` (s) bounds a TCP connect."""
    scheme, sep, rest = url.partition(":")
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
    ``arm_retry_period``: s between arming attempts; ``ack_timeout``: s to wait for a COMMAND_ACK.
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
        name: str = "",
    ) -> None:
        if not 0.0 < keepalive_period <= 0.2:
            raise BaseError(
                f"keepalive_period must be in (0, 0.2] s (setpoints at >= 5 Hz), got {keepalive_period}"
            )
        if not telemetry_rate > 0.0:
            raise BaseError(f"telemetry_rate must be > 0 Hz, got {telemetry_rate}")
        if signing_key is not None and len(signing_key) != 32:
            raise BaseError(f"signing key must be 32 bytes, got {len(signing_key)}")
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
        self.__key = signing_key  # name-mangled; never part of repr, logs or messages
        self._link: _Link | None = None
        self._mav: Any = None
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
        return cls(url, baud=baud, limits=limits, signing_key=key, **opts)

    # ---------------------------------------------------------------- state

    def _reset_state(self) -> None:
        self._t0 = time.monotonic()
        self._last_hb_sent = -math.inf
        self._last_vehicle_hb = -math.inf
        self._vehicle_type: int | None = None
        self._autopilot: int | None = None
        self._custom_mode: int | None = None
        self._armed = False
        self._engaged = False  # connect() finished: GUIDED + armed by us
        self._latched: list[str] = []
        self._lost = False
        self._acks: collections.deque[tuple[int, int, float]] = collections.deque(maxlen=64)
        self._statustext: collections.deque[str] = collections.deque(maxlen=20)
        self._origin: NedOrigin | None = None
        self._lpos: Any = None
        self._att: Any = None
        self._odom: Odometry | None = None
        self._battery_v = math.nan
        self._battery_status_v = math.nan
        self._remaining_sys = math.nan
        self._remaining_bat = math.nan
        self._unhealthy = 0
        #: message name → how it was requested and what the vehicle answered
        self.telemetry_requests: dict[str, str] = {}
        self.rx_errors = 0  #: frames dropped: junk, bad CRC, bad or missing signature
        self.rx_bytes = 0
        self.rx_frames = 0  #: good frames from the vehicle's autopilot
        self._firmware = ""
        self._info: BaseInfo | None = None
        self._others: set[tuple[int, int]] = set()  # (system, component) of other senders seen

    @property
    def warnings(self) -> list[str]:
        """Things a user should know that do not stop the base: telemetry the vehicle refused to
        stream at the requested interval (then requested by the legacy stream groups)."""
        return [
            f"{name}: {how}" for name, how in self.telemetry_requests.items() if not how.endswith("ACCEPTED")
        ]

    @property
    def battery_remaining(self) -> float:
        """Battery charge left (%), BATTERY_STATUS (primary battery) preferred over SYS_STATUS; nan if
        unknown."""
        return self._remaining_bat if math.isfinite(self._remaining_bat) else self._remaining_sys

    @property
    def recent_statustext(self) -> list[str]:
        """The vehicle's latest STATUSTEXT messages, oldest first."""
        return list(self._statustext)

    @property
    def info(self) -> BaseInfo | None:
        """What :meth:`connect` returned, None before."""
        return self._info

    @property
    def keepalive_period(self) -> float:
        return self._keepalive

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
            stamp_ns=time.time_ns(),
            connected=connected,
            battery_v=battery,
            motors_enabled=self._armed,
            mode=self.mode,
            ready=ready,
            faults=tuple(faults),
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
            mav.signing.timestamp = int((max(time.time(), 1420070400) - 1420070400) * 100_000)
            mav.check_signature = types.MethodType(check_signature_first, mav)
        self._mav = mav

    def _require_link(self) -> Any:
        if self._link is None or self._mav is None:
            raise BaseError(f"MAVLink base {self.url}: not connected")
        return self._mav

    def _now_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now - self._last_hb_sent >= HEARTBEAT_PERIOD:
            self._last_hb_sent = now
            self._mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def _command(self, command: int, *params: float, confirmation: int = 0) -> float:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sent = time.monotonic()
        self._require_link().command_long_send(self.system_id, self.component_id, command, confirmation, *p)
        return sent

    def _pump(self, timeout: float) -> bool:
        """Read and handle what arrives for ``timeout`` s (at least what is already buffered), sending
        heartbeats when due. True if new odometry arrived."""
        mav = self._require_link()
        link = self._link
        assert link is not None
        end = time.monotonic() + max(0.0, timeout)
        new = False
        while True:
            self._heartbeat_if_due()
            remaining = end - time.monotonic()
            if remaining <= 0:
                for _ in range(256):  # drain what is already there, bounded
                    data = link.read(0.0)
                    if not data:
                        break
                    new |= self._feed(mav, data)
                break
            next_hb = self._last_hb_sent + HEARTBEAT_PERIOD - time.monotonic()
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
        silent = time.monotonic() - self._last_vehicle_hb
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
            if len(self._others) < 16:
                self._others.add((msg.get_srcSystem(), msg.get_srcComponent()))
            return False
        self.rx_frames += 1
        confirm = getattr(self._link, "confirm_peer", None)
        if confirm is not None:
            confirm()
        if mtype == "HEARTBEAT":
            if msg.autopilot != MAV_AUTOPILOT_INVALID:
                self._on_heartbeat(msg)
        elif mtype == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.gcs_system_id):
                self._acks.append((msg.command, msg.result, time.monotonic()))
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            self._statustext.append(text.rstrip("\x00"))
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
            self._unhealthy = (
                msg.onboard_control_sensors_present
                & msg.onboard_control_sensors_enabled
                & ~msg.onboard_control_sensors_health
            )
        elif mtype == "BATTERY_STATUS":
            if msg.id == 0:
                cells = [c for c in msg.voltages if c != UINT16_UNKNOWN]
                ext = getattr(msg, "voltages_ext", None) or []
                cells += [c for c in ext if c not in (0, UINT16_UNKNOWN)]
                if cells:
                    self._battery_status_v = sum(cells) / 1000.0
                if msg.battery_remaining >= 0:
                    self._remaining_bat = float(msg.battery_remaining)
        elif mtype == "AUTOPILOT_VERSION":
            v = msg.flight_sw_version
            git = bytes(msg.flight_custom_version).rstrip(b"\x00").decode("ascii", "replace")
            self._firmware = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}" + (
                f" ({git})" if git else ""
            )
        return False

    def _on_heartbeat(self, msg: Any) -> None:
        self._last_vehicle_hb = time.monotonic()
        if self._lost:
            log.info("MAVLink %s: vehicle heartbeat back", self.url)
        self._lost = False
        self._vehicle_type = msg.type
        self._autopilot = msg.autopilot
        self._custom_mode = msg.custom_mode
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if self._engaged:
            left = any(f.startswith("vehicle left GUIDED") for f in self._latched)
            if msg.custom_mode != GUIDED and not left:
                text = f"vehicle left GUIDED: now {self.mode}"
                log.warning("MAVLink %s: %s; not re-entering it", self.url, text)
                self._latched.append(text)
            if self._armed and not armed and not any("disarmed" in f for f in self._latched):
                log.warning("MAVLink %s: vehicle disarmed", self.url)
                self._latched.append("vehicle disarmed")
        self._armed = armed

    def _update_odometry(self) -> bool:
        lp, at = self._lpos, self._att
        if lp is None or at is None:
            return False
        if self._origin is None:
            self._origin = NedOrigin(lp.x, lp.y, at.yaw)
        x, y, th, v, w = ned_to_odometry(self._origin, lp.x, lp.y, at.yaw, lp.vx, lp.vy, at.yawspeed)
        self._odom = Odometry(stamp_ns=time.time_ns(), x=x, y=y, theta=th, v=v, w=w)
        return True

    # ---------------------------------------------------------------- waits

    def _wait_ack(self, command: int, since: float, timeout: float) -> int | None:
        """The first final COMMAND_ACK result for ``command`` received after ``since``, or None."""
        end = time.monotonic() + timeout
        while True:
            for cmd, result, t in self._acks:
                if cmd == command and t >= since and result != MAV_RESULT_IN_PROGRESS:
                    return result
            remaining = end - time.monotonic()
            if remaining <= 0:
                return None
            self._pump(min(remaining, 0.02))

    def _wait_until(self, predicate: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not predicate():
            remaining = end - time.monotonic()
            if remaining <= 0:
                return False
            self._pump(min(remaining, 0.02))
        return True

    def _left(self, deadline: float) -> float:
        return max(0.0, deadline - time.monotonic())

    def _last_text(self) -> str:
        return f"; vehicle said: {self._statustext[-1]!r}" if self._statustext else ""

    # ---------------------------------------------------------------- Base

    def connect(self, timeout: float = 10.0) -> BaseInfo:
        """Open the link, find the vehicle, request telemetry, GUIDED, arm (retrying until
        ``timeout`` s). Raises BaseError naming the link and the step that failed."""
        self.close()
        self._reset_state()
        deadline = time.monotonic() + timeout
        self._open(timeout)
        try:
            self._find_vehicle(deadline)
            self._request_telemetry(deadline)
            self._request_version(deadline)
            if self._armed and self._custom_mode != GUIDED:
                raise BaseError(
                    f"MAVLink vehicle on {self.url} is armed in {self.mode}: someone else is driving it; "
                    "disarm it (or switch it to GUIDED) first"
                )
            self._set_guided(deadline)
            self._arm(deadline)
            self._engaged = True
            self.send_velocity(0.0, 0.0)
        except BaseError:
            self._close_link()
            raise
        assert self._info is not None
        i = self._info
        self._info = BaseInfo(i.protocol, i.name, i.robot_class, i.subclass, self._firmware)
        return self._info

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

    def _request_telemetry(self, deadline: float) -> None:
        interval_us = 1e6 / self.telemetry_rate
        for name, (msg_id, stream) in TELEMETRY.items():
            result = None
            for attempt in range(2):
                budget = min(self.ack_timeout, self._left(deadline))
                if budget <= 0:
                    break
                sent = self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, confirmation=attempt)
                result = self._wait_ack(MAV_CMD_SET_MESSAGE_INTERVAL, sent, budget)
                if result is not None:
                    break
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

    def _set_guided(self, deadline: float) -> None:
        attempts, last = 0, None
        while self._custom_mode != GUIDED:
            if time.monotonic() >= deadline:
                state = "armed" if self._armed else "disarmed"
                raise BaseError(
                    f"MAVLink vehicle on {self.url} did not enter GUIDED after {attempts} requests "
                    f"(now {self.mode}, {state}; last answer {_said(last)}){self._last_text()}"
                )
            sent = self._command(
                MAV_CMD_DO_SET_MODE,
                MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                GUIDED,
                confirmation=min(attempts, 255),
            )
            attempts += 1
            last = self._wait_ack(MAV_CMD_DO_SET_MODE, sent, min(self.ack_timeout, self._left(deadline)))
            if last == MAV_RESULT_ACCEPTED:
                # the next heartbeat confirms; allow a little over one heartbeat period
                self._wait_until(lambda: self._custom_mode == GUIDED, min(1.5, self._left(deadline)))
            elif last is not None:
                self._pump(min(self.arm_retry_period, self._left(deadline)))

    def _arm(self, deadline: float) -> None:
        refused, last = 0, None
        while not self._armed:
            if time.monotonic() >= deadline:
                raise BaseError(
                    f"MAVLink vehicle on {self.url} not armed: refused {refused} times "
                    f"(last answer {_said(last)}){self._last_text()}"
                )
            sent = self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0, confirmation=min(refused, 255))
            answer = self._wait_ack(
                MAV_CMD_COMPONENT_ARM_DISARM, sent, min(self.ack_timeout, self._left(deadline))
            )
            if answer == MAV_RESULT_ACCEPTED:
                self._wait_until(lambda: self._armed, min(1.5, self._left(deadline)))
            elif answer is not None:
                # keep the last real answer: an attempt cut short by the deadline says nothing new
                last = answer
                refused += 1
                log.info("MAVLink %s: arming refused (%s)%s", self.url, _said(last), self._last_text())
                self._pump(min(self.arm_retry_period, self._left(deadline)))
        if self._custom_mode != GUIDED:
            raise BaseError(
                f"MAVLink vehicle on {self.url} armed but left GUIDED (now {self.mode}){self._last_text()}"
            )

    def send_velocity(self, u1: float, u2: float) -> None:
        """Send one setpoint (u1 m/s forward, u2 rad/s CCW) and a heartbeat when due. While the base is
        not ready (left GUIDED, disarmed, e-stopped, link lost) the setpoint sent is zero."""
        fields = setpoint_fields(u1, u2)
        mav = self._require_link()
        if not self.status.ready:
            fields = setpoint_fields(0.0, 0.0)
        self._heartbeat_if_due()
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

    def resume(self, timeout: float = 10.0) -> None:
        """After a latched fault (left GUIDED, disarmed, e-stop): clear it, set GUIDED while disarmed and
        arm again — an explicit decision of the caller, never automatic."""
        self._require_link()
        deadline = time.monotonic() + timeout
        self._engaged = False
        self._latched.clear()
        since = time.monotonic()
        if not self._wait_until(lambda: self._last_vehicle_hb >= since, min(2.0, self._left(deadline))):
            raise BaseError(f"MAVLink vehicle on {self.url}: no heartbeat, cannot resume")
        if self._armed and self._custom_mode != GUIDED:
            self._disarm(force=False)
        self._set_guided(deadline)
        self._arm(deadline)
        self._engaged = True
        self.send_velocity(0.0, 0.0)

    def close(self) -> None:
        """Zero setpoint, disarm if armed, close the link. Safe twice and after a lost link (then the
        disarm is sent once without waiting for an answer)."""
        if self._link is None:
            return
        self._engaged = False  # our own disarm is not a fault
        try:
            if self._armed and not self._lost:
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
