"""A fake MAVLink ground vehicle that behaves like ArduPilot Rover, on UDP, TCP or a pseudo-terminal.

It uses pymavlink's generated dialect classes for framing (as ArduPilot uses its generated C); the
vehicle logic is its own, written from the ArduPilot Rover facts:

* system 1, component 1, HEARTBEAT at 1 Hz: type GROUND_ROVER, autopilot ARDUPILOTMEGA, base_mode =
  CUSTOM_MODE_ENABLED | GUIDED_ENABLED (in GUIDED) | SAFETY_ARMED (armed), custom_mode = the Rover
  mode number (MANUAL 0, ACRO 1, STEERING 3, HOLD 4, LOITER 5, ... AUTO 10, RTL 11, GUIDED 15).
* the boot (:class:`RoverBoot`, times in s since power-on = :meth:`start`): INITIALISING (custom mode
  16) for ``initialising_s`` (a mode asked for meanwhile is accepted and shown), then ``ArduPilot
  Ready`` and ``initial_mode`` (MANUAL by default), which resets a mode asked for during the boot with
  ``Flight mode change failed``; arming refused in every mode until ``manual_arm_s`` (``Arm: Accels
  inconsistent``, ``Arm: Gyros inconsistent``) and in the modes that need a position (GUIDED, AUTO,
  ...) until ``prearm_s`` (``Arm: AHRS: waiting for home``, ``Arm: AHRS: not using configured AHRS
  type``), each refusal a COMMAND_ACK FAILED (4) after its texts; forced arming (param2 2989 / 21196)
  skips the checks. Failing checks are also reported unasked as ``PreArm: ...`` every
  ``prearm_report_s`` and on MAV_CMD_RUN_PREARM_CHECKS (401; TEMPORARILY_REJECTED when armed).
  SYS_STATUS (MAV_SYS_STATUS_PREARM_CHECK healthy when the checks pass in the current mode; GPS and
  AHRS health), EKF_STATUS_REPORT (uninitialised; attitude and velocity in constant-position mode; then
  a position) and GPS_RAW_INT (no fix, then a 3D fix) follow the same phases. Without ``boot`` the
  fake keeps its first model: no INITIALISING, arming refused in every mode until ``ready_delay``.
  Setpoints are ignored until ``prearm_s``; once armed, modes that need a position are refused until
  then (when disarmed any mode goes).
* every mode change (a ground station's, the pilot's :meth:`FakeRover.pilot_set_mode`, a failsafe, the
  end of the boot) is announced at once with a HEARTBEAT, as ArduPilot's ``set_mode`` does.
* SET_POSITION_TARGET_LOCAL_NED: ignored outside GUIDED and before ready; frames 1, 7, 8, 9 only;
  rejected with the STATUSTEXT ``Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask``
  (two chunks) unless the three acceleration-ignore bits are set; position wins over velocity;
  velocity + yaw rate → turn rate and speed (yaw rate positive CLOCKWISE, FRD), reverse only when
  vx < 0 with a yaw or yaw rate; velocity only → heading and speed; yaw rate only → turn in place;
  speed clamped to ``wp_speed``. No new target for 3 s → ``target not received last 3secs,
  stopping``, the vehicle stops and stays in GUIDED.
* COMMAND_LONG / COMMAND_INT: DO_SET_MODE (176), COMPONENT_ARM_DISARM (400), SET_MESSAGE_INTERVAL
  (511; DENIED with ``No ap_message for mavlink id (N)`` for a message it does not send, such as
  ODOMETRY 331), REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520); anything else is
  UNSUPPORTED. SET_ATTITUDE_TARGET (thrust × WP_SPEED and body yaw rate) is honoured in GUIDED
  too. SET_MODE is answered with a COMMAND_ACK whose command is 11, as ArduPilot does.
  REQUEST_DATA_STREAM (legacy groups) is honoured.
* telemetry: SYS_STATUS, ATTITUDE, BATTERY_STATUS streamed by default; LOCAL_POSITION_NED only when
  asked for (as ArduPilot's default stream). The local NED frame is the odometry frame: origin where
  the rover booted, north = its heading at boot, east = its right; yaw clockwise from north.
* optional GCS failsafe (heartbeats from system ``gcs_sysid``): ``fs_gcs_timeout`` + ``fs_timeout`` s
  after the last one → HOLD; it stays in HOLD after heartbeats resume.
* optional MAVLink 2 signing: outgoing frames signed; unsigned incoming frames dropped unless
  ``accept_unsigned`` (ArduPilot's channel 0 does accept them).
* range sensors (:class:`RoverSensors`), ray-cast against ``obstacles`` (a :class:`sim_hw.sonar.Obstacles`:
  walls, boxes, pillars and a scenario's moving boxes, on the world's time) with :mod:`sim_hw.sonar`: a
  forward rangefinder as the autopilot streams it, DISTANCE_SENSOR (id 0, orientation NONE, cm; not
  streamed until asked with SET_MESSAGE_INTERVAL or the EXTRA3 stream group; no echo = max_distance +
  1), and a planar lidar behind a proximity bridge, a companion computer the autopilot routes to the
  ground station: OBSTACLE_DISTANCE from component 196 (MAV_COMP_ID_OBSTACLE_AVOIDANCE) at its own
  ``scan_rate``, BODY_FRD, 5° elements from ``-fov/2`` (``angle_offset``) clockwise, UINT16_MAX where
  the lidar does not look, max_distance + 1 where it sees nothing. Gaussian noise (seeded).
* contact (the rover has no bumpers): the footprint touching an obstacle stops the vehicle at once (an
  emergency stop of the world, its wheels held where it hit), is logged and counted
  (:attr:`FakeRover.contacts`), and while it lasts the vehicle cannot drive further into it (it can back
  away or turn off it). Nothing tells the
  ground station: ArduPilot does not know it hit something.

Time is read only through ``clock`` (:data:`robot_driver.clock.WALL` by default); the vehicle's logic of
one iteration is :meth:`FakeRover._tick` (and ``_handle`` for what arrived), the thread loop
(:meth:`FakeRover._run`) only waits on the links.

For tests: :attr:`FakeRover.arm_events` (time, mode) of every arming, :attr:`FakeRover.mode_changes`,
:attr:`FakeRover.setpoints` (time, mode, armed, vx, yaw rate) of every SET_POSITION_TARGET_LOCAL_NED
received.

Run it in a thread: ``with FakeRover(world, udp_port=14551) as r: ...``.
"""

from __future__ import annotations

import collections
import hashlib
import math
import select
import sys
import threading
import types
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from robot_driver.clock import WALL, Clock
from sim_hw import sonar as sn
from sim_hw.fake_base import FakeBase
from sim_hw.faults import FaultConfig, FaultRunner, FaultyLink
from sim_hw.links import Link, PtyLink, TcpServerLink, UdpLink
from sim_hw.world import DiffDriveWorld, wrap_angle

__all__ = ["FakeRover", "ROVER_MODES", "RoverBoot", "RoverSensors"]

ROVER_MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
               "DOCK": 8, "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15,
               "INITIALISING": 16}
MODE_NAMES = {v: k for k, v in ROVER_MODES.items()}
GUIDED = 15
HOLD = 4
INITIALISING = 16
NEEDS_POSITION = {5, 6, 8, 9, 10, 11, 12, 15}
SETTABLE = set(ROVER_MODES.values()) - {16}

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

FORCE_ARM = (2989, 21196)

ACC_IGNORE = 64 | 128 | 256
POS_IGNORE = 1 | 2 | 4
VEL_IGNORE = 8 | 16 | 32
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048
ALLOWED_FRAMES = (1, 7, 8, 9)
BODY_FRAMES = (8, 9)

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_BATTERY_STATUS = 147
MSG_AUTOPILOT_VERSION = 148
MSG_EKF_STATUS_REPORT = 193
MSG_DISTANCE_SENSOR = 132
STREAMABLE = (MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_BATTERY_STATUS,
              MSG_GPS_RAW_INT, MSG_EKF_STATUS_REPORT, MSG_DISTANCE_SENSOR)
#: ArduPilot's legacy stream groups: EXTENDED_STATUS (2) carries GPS_RAW_INT, EXTRA3 (12) the EKF report
DATA_STREAM_GROUPS = {0: (MSG_SYS_STATUS, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_BATTERY_STATUS,
                          MSG_GPS_RAW_INT, MSG_EKF_STATUS_REPORT),
                      2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT), 6: (MSG_LOCAL_POSITION_NED,), 10: (MSG_ATTITUDE,),
                      12: (MSG_BATTERY_STATUS, MSG_EKF_STATUS_REPORT, MSG_DISTANCE_SENSOR)}
DEFAULT_RATES = {MSG_HEARTBEAT: 1.0, MSG_SYS_STATUS: 1.0, MSG_ATTITUDE: 4.0, MSG_BATTERY_STATUS: 1.0,
                 MSG_LOCAL_POSITION_NED: 0.0, MSG_GPS_RAW_INT: 1.0, MSG_EKF_STATUS_REPORT: 1.0,
                 MSG_DISTANCE_SENSOR: 0.0}
MAV_CMD_RUN_PREARM_CHECKS = 401
PREARM_CHECK_BIT = 0x10000000  #: MAV_SYS_STATUS_PREARM_CHECK
AHRS_BIT = 0x200000  #: MAV_SYS_STATUS_AHRS
#: EKF_STATUS_REPORT flags by boot phase: uninitialised; attitude + velocity + vertical position in
#: constant-position mode (no GPS yet); horizontal position (relative, absolute, predicted) as well
EKF_BOOTING = 1024
EKF_NO_POSITION = 1 | 2 | 4 | 32 | 128
EKF_POSITION = 1 | 2 | 4 | 8 | 16 | 32 | 256 | 512
HOME = (43.7199, 10.4080)  #: deg, where the fake's GPS says it is (any fixed point does)
SIGNING_EPOCH = 1420070400  #: 2015-01-01, the MAVLink signing timestamp's origin (s)
PROXIMITY_COMPONENT = 196  #: MAV_COMP_ID_OBSTACLE_AVOIDANCE: the proximity bridge's component id
UINT16_MAX = 0xFFFF
CONTACT_REACH = 0.005  #: m: the footprint this close to a surface touches it


@dataclass(frozen=True)
class RoverSensors:
    """The fake rover's range sensors, body frame (x forward, y left; m, deg counter-clockwise), and its
    footprint (front, rear, width m) for contact. ``rangefinder``: (x, y, heading_deg) or None;
    ``scan_fov_deg`` 0 = no lidar. Distances go out in cm, as MAVLink has them."""

    footprint: tuple[float, float, float] = sn.FOOTPRINTS["rover"]
    rangefinder: tuple[float, float, float] | None = (0.25, 0.0, 0.0)
    rangefinder_id: int = 0
    rangefinder_fov_deg: float = 10.0
    rangefinder_range: tuple[float, float] = (0.05, 8.0)  #: m, min and max
    scan_origin: tuple[float, float] = (0.0, 0.0)  #: m, the lidar's position
    scan_fov_deg: float = 180.0  #: deg, centred ahead; 0 = no lidar
    scan_increment_deg: float = 5.0
    scan_range: tuple[float, float] = (0.1, 8.0)  #: m
    scan_rate: float = 10.0  #: Hz, the bridge's OBSTACLE_DISTANCE
    noise_std: float = 0.01  #: m, per reading

    def __post_init__(self) -> None:
        if not (0.0 <= self.scan_fov_deg <= 360.0 and 0.0 < self.scan_increment_deg <= 90.0
                and self.scan_fov_deg / self.scan_increment_deg < 72.0 + 1e-9 or self.scan_fov_deg == 0.0):
            raise ValueError(f"rover sensors: scan_fov_deg {self.scan_fov_deg} / scan_increment_deg "
                             f"{self.scan_increment_deg}: at most 72 elements of OBSTACLE_DISTANCE")
        for name in ("rangefinder_range", "scan_range"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi <= 650.0:
                raise ValueError(f"rover sensors: {name} {lo}, {hi} m: expected 0 <= min < max <= 650")
        if not (self.scan_rate > 0 and self.noise_std >= 0):
            raise ValueError("rover sensors: scan_rate must be > 0 Hz and noise_std >= 0 m")


@dataclass(frozen=True)
class RoverBoot:
    """How the fake comes up after power-on, in s since :meth:`FakeRover.start` (see the module
    docstring): ``initialising_s`` (mode INITIALISING), ``manual_arm_s`` (until then no arming in any
    mode), ``prearm_s`` (until then no arming in a mode that needs a position, GUIDED included),
    ``prearm_report_s`` (period of the unasked ``PreArm:`` texts; ArduPilot: 30 s). The defaults are a
    fast but complete boot; :data:`SITL_BOOT` is what ArduPilot Rover SITL does from power-on."""

    initialising_s: float = 0.5
    manual_arm_s: float = 1.0
    prearm_s: float = 2.0
    prearm_report_s: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 3600.0:
                raise ValueError(f"rover boot: {f.name} must be a number of seconds in [0, 3600], got {v!r}")
        if not self.initialising_s <= self.manual_arm_s <= self.prearm_s:
            raise ValueError(f"rover boot: expected initialising_s <= manual_arm_s <= prearm_s, got "
                             f"{self.initialising_s:g}, {self.manual_arm_s:g}, {self.prearm_s:g}")
        if self.prearm_report_s <= 0:
            raise ValueError(f"rover boot: prearm_report_s must be > 0 s, got {self.prearm_report_s!r}")

    @classmethod
    def from_value(cls, value: Any, source: str = "rover_boot") -> RoverBoot:
        """A boot model from a mapping of its fields, or the name ``sitl`` (:data:`SITL_BOOT`); errors
        (ValueError) name ``source`` and the field."""
        if isinstance(value, str):
            if value == "sitl":
                return SITL_BOOT
            raise ValueError(f"{source}: expected a mapping of {', '.join(f.name for f in fields(cls))} "
                             f"or 'sitl', got {value!r}")
        if not isinstance(value, Mapping):
            raise ValueError(f"{source}: expected a mapping of boot times (s), got {type(value).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in value if k not in known)
        if unknown:
            raise ValueError(f"{source}: unknown field(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
        try:
            return cls(**{str(k): v for k, v in value.items()})
        except ValueError as exc:
            raise ValueError(f"{source}: {str(exc).removeprefix('rover boot: ')}") from None

    def phase(self, t: float) -> str:
        """``initialising``, ``settling`` (no arming), ``no position`` (MANUAL arms, GUIDED does not),
        ``ready``."""
        if t < self.initialising_s:
            return "initialising"
        if t < self.manual_arm_s:
            return "settling"
        if t < self.prearm_s:
            return "no position"
        return "ready"


#: ArduPilot Rover SITL (rover-skid, default parameters) from power-on, as observed: INITIALISING about
#: 1.3 s, MANUAL arms after about 25 s, GUIDED after about 41 s (the EKF uses the GPS).
SITL_BOOT = RoverBoot(initialising_s=1.3, manual_arm_s=25.0, prearm_s=41.0, prearm_report_s=30.0)


def _signature_then_timestamp(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """ArduPilot's order (the C library's ``mavlink_signature_check``): the signature, then the stream's
    timestamp. pymavlink checks the timestamp first and records it even for a bad signature, which lets
    one forged far-future frame lock the real ground station out."""
    s = mav.signing
    if hashlib.sha256(bytes(s.secret_key) + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
        return False
    ts = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
    key = (msgbuf[-13], src_system, src_component)
    if key in s.stream_timestamps:
        if ts <= s.stream_timestamps[key]:
            return False
    elif ts + 6_000_000 < s.timestamp:  # a new stream at most one minute behind
        return False
    s.stream_timestamps[key] = ts
    s.timestamp = max(s.timestamp, ts)
    return True


@dataclass
class _Peer:
    link: FaultyLink
    mav: Any
    prox: Any = None  #: the proximity bridge's encoder (its own component id, same signing)
    rx_errors: int = 0
    frames: int = 0
    rates: dict[int, float] = field(default_factory=dict)  #: msg id → Hz (0 = off)
    next_due: dict[int, float] = field(default_factory=dict)


class FakeRover(FakeBase):
    """A fake ArduPilot Rover for ``world``.

    Links (at least one): ``udp_port`` (listen, answer the last sender), ``udp_out`` ((host, port) to
    send to, a ground station listening with ``udpin``), ``tcp_port`` (server, one client; 0 = any
    free port), ``pty`` / ``symlink`` (pseudo-terminal). Behaviour: ``boot`` (a :class:`RoverBoot`, a
    mapping of its fields or ``"sitl"``; None: the first model, no INITIALISING and no arming in any
    mode for ``ready_delay`` s), ``wp_speed`` (m/s, WP_SPEED), ``max_turn_rate`` (rad/s),
    ``guided_timeout`` (s), ``initial_mode`` (Rover mode number, INITIAL_MODE), ``gcs_failsafe``
    (FS_GCS_ENABLE), ``gcs_sysid`` (255), ``fs_gcs_timeout`` / ``fs_timeout`` (s), ``signing_key`` (32
    bytes; enables signing), ``accept_unsigned``, ``stream_rates`` ({msg id: Hz} over the defaults),
    ``battery_v`` (V), ``faults``, ``step_world``, ``log``, ``clock``
    (:data:`robot_driver.clock.WALL`), ``obstacles`` (what the range sensors see and the footprint can
    touch), ``sensors`` (a :class:`RoverSensors`; None: none fitted), ``seed`` (their noise). Life
    cycle (``start``, ``stop``, ``with``, ``where``, ``pty_path``, ``tcp_port``): :class:`FakeBase`.
    """

    thread_name = "fake-rover"

    def __init__(self, world: DiffDriveWorld, *, udp_port: int | None = None,
                 udp_out: tuple[str, int] | None = None, tcp_port: int | None = None,
                 pty: bool = False, symlink: str | None = None, host: str = "127.0.0.1",
                 ready_delay: float = 3.0, wp_speed: float = 1.0, max_turn_rate: float = math.radians(120),
                 guided_timeout: float = 3.0, initial_mode: int = 0, gcs_failsafe: bool = False,
                 gcs_sysid: int = 255, fs_gcs_timeout: float = 5.0, fs_timeout: float = 1.5,
                 signing_key: bytes | None = None, accept_unsigned: bool = False,
                 stream_rates: dict[int, float] | None = None, battery_v: float = 12.6,
                 faults: FaultConfig | dict[str, Any] | None = None, step_world: bool = True,
                 log=None, boot: RoverBoot | Mapping[str, Any] | str | None = None,
                 clock: Clock = WALL, links: list[Link] | None = None, obstacles: sn.Obstacles | None = None,
                 sensors: RoverSensors | None = RoverSensors(), seed: int = 0) -> None:
        super().__init__()
        self.world = world
        self.log = log if log is not None else (lambda m: print(f"fake rover: {m}", file=sys.stderr))
        if initial_mode not in SETTABLE:
            raise ValueError(f"FakeRover: initial_mode {initial_mode} is not a Rover mode number "
                             f"({', '.join(f'{k}={v}' for k, v in ROVER_MODES.items())})")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"FakeRover: signing_key must be 32 bytes, got {len(signing_key)}")
        self.clock = clock
        if boot is None:
            d = max(0.0, float(ready_delay))
            self.boot = RoverBoot(initialising_s=0.0, manual_arm_s=d, prearm_s=d, prearm_report_s=30.0)
        else:
            self.boot = boot if isinstance(boot, RoverBoot) else RoverBoot.from_value(boot, "FakeRover boot")
        self.ready_delay = self.boot.prearm_s
        self.initial_mode = initial_mode
        self.wp_speed = wp_speed
        self.max_turn_rate = max_turn_rate
        self.guided_timeout = guided_timeout
        self.gcs_failsafe = gcs_failsafe
        self.gcs_sysid = gcs_sysid
        self.fs_gcs_timeout = fs_gcs_timeout
        self.fs_timeout = fs_timeout
        self.signing_key = signing_key
        self.accept_unsigned = accept_unsigned
        self.battery_v = battery_v
        self.step_world = step_world
        self.rates = dict(DEFAULT_RATES)
        self.rates.update(stream_rates or {})
        self.obstacles = obstacles if obstacles is not None else sn.Obstacles()
        self.sensors = sensors
        self._rng = np.random.default_rng(seed)
        self._next_scan = 0.0
        self.contact = False  #: the footprint touches an obstacle now
        self.contacts = 0  #: how many times it touched one
        self.contact_events: list[tuple[float, float, float]] = []  #: (s since power-on, x, y) of each
        self.scans_sent = 0
        self.ranges_sent = 0
        self.fault_config = faults if isinstance(faults, FaultConfig) else FaultConfig.from_dict(faults)
        raw: list[Link] = list(links or ())
        try:
            if udp_port is not None or udp_out is not None:
                raw.append(UdpLink(udp_port, host, out=udp_out))
            if tcp_port is not None:
                raw.append(TcpServerLink(tcp_port, host))
            if pty or symlink is not None:
                raw.append(PtyLink(symlink))
        except Exception:
            for lk in raw:
                lk.close()
            raise
        if not raw:
            raise ValueError("FakeRover: give udp_port, udp_out, tcp_port, pty/symlink or links")
        self.links = [FaultyLink(lk, self.fault_config, clock=clock.monotonic) for lk in raw]
        self._peers = [self._new_peer(lk) for lk in self.links]
        self._faults = FaultRunner(self.fault_config, self, log=self.log)
        self._lock = threading.RLock()
        self._t0 = clock.monotonic()
        # vehicle state
        self.mode = INITIALISING if self.boot.initialising_s > 0 else initial_mode
        self._booted = self.boot.initialising_s <= 0
        self.armed = False
        self.ready = self.boot.prearm_s <= 0
        self._arm_attempts = 0
        self._last_prearm_report = 0.0
        self._gps_detected = False
        self._sub = "stop"  #: guided sub-mode: stop, turn_rate_speed, heading_speed, position
        self._target: tuple[float, ...] = ()
        self._last_target = 0.0
        self._gcs_last_hb: float | None = None
        self.failsafe = False
        self._statustext_id = 0
        self.statustexts: list[str] = []  #: every STATUSTEXT sent (for tests and the status line)
        self.acks: list[tuple[int, int]] = []  #: (command, result) sent
        self.arm_events: list[tuple[float, int]] = []  #: (s since power-on, mode) of every arming
        self.mode_changes: list[tuple[float, int, int, str]] = []  #: (s, from, to, who: gcs/pilot/...)
        #: (s since power-on, mode, armed, vx m/s, yaw_rate rad/s) of every SET_POSITION_TARGET_LOCAL_NED
        #: for us, whatever the fake did with it (the last 4096)
        self.setpoints: collections.deque[tuple[float, int, bool, float, float]] = collections.deque(
            maxlen=4096)

    # ------------------------------------------------------------------ life cycle
    def _new_peer(self, link: FaultyLink) -> _Peer:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = int((self.clock.time_ns() / 1e9 - SIGNING_EPOCH) * 1e5)
            mav.signing.allow_unsigned_callback = self._allow_unsigned
            mav.check_signature = types.MethodType(_signature_then_timestamp, mav)
        prox = mavlink.MAVLink(None, srcSystem=1, srcComponent=PROXIMITY_COMPONENT)
        if self.signing_key is not None:
            prox.signing.secret_key = self.signing_key
            prox.signing.sign_outgoing = True
            prox.signing.link_id = 0
            prox.signing.timestamp = int((self.clock.time_ns() / 1e9 - SIGNING_EPOCH) * 1e5)
        return _Peer(link, mav, prox)

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        return self.accept_unsigned or msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS

    @property
    def udp_port(self) -> int | None:
        for lk in self.links:
            if isinstance(lk.inner, UdpLink):
                return lk.inner.port
        return None

    def _on_start(self) -> None:
        self._t0 = self.clock.monotonic()  # power-on: the boot's times count from here

    def set_stop_button(self, pressed: bool) -> None:
        """A hardware kill switch: disarms (the fault runner's ``stop_button``)."""
        if pressed:
            with self._lock:
                self._disarm("kill switch")

    def pilot_set_mode(self, mode: int | str) -> float:
        """The pilot's mode switch (an RC channel): the mode changes now, armed or not, announced at once
        with a heartbeat; a mode that needs a position is refused while there is none (``Flight mode
        change failed``). Returns the fake's time of the change (s since power-on)."""
        number = ROVER_MODES[mode] if isinstance(mode, str) else int(mode)
        with self._lock:
            n = len(self.mode_changes)
            self._set_mode(number, "pilot")
            return self.mode_changes[-1][0] if len(self.mode_changes) > n else self._now()

    def say(self, text: str, severity: int = 6) -> None:
        """Send a STATUSTEXT now (boot chatter, a test's own text)."""
        with self._lock:
            self._text(severity, text)

    # ------------------------------------------------------------------ status
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {"mode": self.mode_name, "armed": self.armed, "ready": self.ready,
                    "boot": self.boot.phase(self._now()),
                    "failsafe": self.failsafe, "guided": self._sub, "true_pose": tuple(self.world.true_pose),
                    "true_velocity": self.world.true_velocity,
                    "rx_errors": sum(p.rx_errors for p in self._peers),
                    "frames": sum(p.frames for p in self._peers), "contacts": self.contacts}

    def status_line(self) -> str:
        s = self.status()
        x, y, th = s["true_pose"]
        v, w = s["true_velocity"]
        arm = "ARMED" if s["armed"] else "disarmed"
        ready = "" if s["ready"] else f" ({s['boot']})"
        return (f"{s['mode']:8s} {arm:8s}{ready} {s['guided']:15s} v={v:+.3f} m/s w={w:+.3f} rad/s "
                f"truth x={x:+.3f} y={y:+.3f} th={math.degrees(th):+7.1f}° frames {s['frames']} "
                f"bad {s['rx_errors']}")

    # ------------------------------------------------------------------ loop
    def _now(self) -> float:
        return self.clock.monotonic() - self._t0

    def begin(self) -> None:
        """Power on and start the loop's clock (``start()`` does it for the thread; a lockstep run calls
        it, then :meth:`tick`)."""
        self._on_start()
        self._last = self.clock.monotonic()

    def _advance(self) -> None:
        """Move the world to now and apply the scheduled faults."""
        now_m = self.clock.monotonic()
        if self.step_world and now_m > self._last:
            self.world.step(min(now_m - self._last, 1.0))
        self._last = now_m
        self._faults.update(now_m - self._t0)

    def _service(self) -> None:
        """Take what the links brought, then one step of the vehicle (modes, targets, telemetry)."""
        for i, p in enumerate(self._peers):
            for ev in p.link.poll(0.0):
                if ev.kind == "connected" and isinstance(p.link.inner, TcpServerLink):
                    p = self._peers[i] = self._new_peer(p.link)
                elif ev.kind == "data":
                    self._receive(p, ev.data)
        with self._lock:
            self._tick(self._now())

    def tick(self) -> None:
        """One pass of the loop without waiting (a lockstep run calls it at its control period and when
        a datagram arrives)."""
        self._advance()
        self._service()

    def _run(self) -> None:
        self._last = self.clock.monotonic()
        try:
            while self._running.is_set():
                self._advance()
                fds = [fd for lk in self.links for fd in lk.fds()]
                try:
                    select.select(fds, [], [], 0.01) if fds else self.clock.sleep(0.01)
                except (OSError, ValueError):
                    self.clock.sleep(0.01)
                self._service()
        except Exception as exc:
            self.log(f"loop stopped by an error: {exc!r}")
            self.world.emergency_stop()
            raise

    def _tick(self, t: float) -> None:
        self._boot_tick(t)
        if self.mode == GUIDED and self._sub in ("turn_rate_speed", "heading_speed"):
            if t - self._last_target > self.guided_timeout:
                self._text(4, "target not received last 3secs, stopping")
                self._sub = "stop"
                self._target = ()
        if self.gcs_failsafe and self._gcs_last_hb is not None:
            quiet = t - self._gcs_last_hb
            if not self.failsafe and quiet > self.fs_gcs_timeout + self.fs_timeout:
                self.failsafe = True
                self._text(2, "Failsafe: GCS")
                if self.mode != HOLD:
                    self._set_mode(HOLD, "failsafe")
        self._touch(t)
        self._control()
        self._scan(t)
        for p in self._peers:
            if not p.link.has_client:
                continue
            for msg_id in STREAMABLE:
                hz = p.rates.get(msg_id, self.rates.get(msg_id, 0.0))
                if hz <= 0 or (msg_id == MSG_DISTANCE_SENSOR and not self._has_rangefinder):
                    continue
                due = p.next_due.get(msg_id, t)
                if t >= due:
                    p.next_due[msg_id] = max(due + 1.0 / hz, t)
                    self._send(p, self._telemetry(p, msg_id, t))

    # ------------------------------------------------------------------ the boot
    def _boot_tick(self, t: float) -> None:
        b = self.boot
        if not self._booted and t >= b.initialising_s:
            self._booted = True
            if self.mode != INITIALISING:
                self._text(4, "Flight mode change failed")  # what was asked during the boot is lost
            self._set_mode(self.initial_mode, "boot")
            self._text(6, "ArduPilot Ready")
        if not self._gps_detected and self._booted and t >= max(b.initialising_s, 0.25 * b.prearm_s):
            self._gps_detected = True
            if b.prearm_s > 0:
                self._text(6, "GPS 1: detected u-blox")
        if not self.ready and t >= b.prearm_s:
            self.ready = True
            self._text(6, "EKF3 IMU0 is using GPS")
            self._text(6, "AHRS: EKF3 active")
        if self._booted and not self.armed and t - self._last_prearm_report >= b.prearm_report_s:
            self._last_prearm_report = t
            for reason in self._failing_checks(t, self.mode):
                self._text(2, f"PreArm: {reason}")

    def _failing_checks(self, t: float, mode: int) -> list[str]:
        """The arming checks that fail at ``t`` (s since power-on) in ``mode``, as ArduPilot words them
        (without the ``Arm: `` / ``PreArm: `` prefix); empty when arming would be accepted."""
        b = self.boot
        if t < b.initialising_s:
            return ["System not initialised"]
        out = []
        if t < b.manual_arm_s:
            out += ["Accels inconsistent", "Gyros inconsistent"]
        if t < b.prearm_s and mode in NEEDS_POSITION:
            late = t >= b.manual_arm_s and self._arm_attempts % 2
            out.append("AHRS: not using configured AHRS type" if late else "AHRS: waiting for home")
        return out

    def _gps_fix(self, t: float) -> tuple[int, int]:
        """(GPS_RAW_INT fix type, satellites) at ``t``: no fix until half-way to ``prearm_s``."""
        if self.ready or (self._booted and t >= 0.5 * self.boot.prearm_s):
            return 3, 10
        return 1, 0

    # ------------------------------------------------------------------ guided control
    def _yaw_ned(self) -> float:
        return wrap_angle(-self.world.odometry().theta)

    def _control(self) -> None:
        if not (self.armed and self.mode == GUIDED and self.ready) or self._sub == "stop":
            if self.world.target_velocity != (0.0, 0.0):
                self.world.stop()
            return
        if self._sub == "turn_rate_speed":
            speed, yaw_rate_cw = self._target
            self._drive(speed, -yaw_rate_cw)
            return
        yaw = self._yaw_ned()
        if self._sub == "heading_speed":
            heading, speed = self._target
        else:  # position
            ox, oy, _ = self.world.odometry()
            n, e = ox, -oy
            tn, te = self._target
            dist = math.hypot(tn - n, te - e)
            if dist < 0.1:
                self._sub = "stop"
                self.world.stop()
                return
            heading = math.atan2(te - e, tn - n)
            speed = min(self.wp_speed, 0.8 * dist + 0.05)
        err = wrap_angle(heading - yaw)
        rate_cw = max(-self.max_turn_rate, min(self.max_turn_rate, 2.0 * err))
        fwd = speed * max(0.0, math.cos(err)) if speed >= 0 else speed * max(0.0, math.cos(err))
        self._drive(fwd, -rate_cw)

    def _drive(self, v: float, w: float) -> None:
        """Command the world, except further into an obstacle the footprint touches."""
        if self.contact and self._contact_side * v > 0:
            v = 0.0  # pushing against it: the wheels stay stalled
        elif self._contact_stall and (v or w):
            self._release_stall()  # backing away or turning off it
        self.world.command(v, w)

    def _release_stall(self) -> None:
        self._contact_stall = False
        self.world.set_stall(False, False)

    # ------------------------------------------------------------------ sensors and contact
    @property
    def _has_rangefinder(self) -> bool:
        return self.sensors is not None and self.sensors.rangefinder is not None

    def _obstacles_present(self) -> bool:
        o = self.obstacles
        return bool(o.room or o.boxes or o.cylinders or o.moving)

    def _touch(self, t: float) -> None:
        """The footprint against the obstacles: a new contact stops the vehicle and is logged."""
        if self.sensors is None or not self._obstacles_present():
            return
        w = self.world
        pose, wt = w.true_pose, w.time
        fp = self.sensors.footprint
        if sn.footprint_clearance(self.obstacles, wt, pose, fp) > CONTACT_REACH:
            self.contact = False
            if self._contact_stall:
                self._release_stall()
            return
        if not self.contact:
            front, rear = sn.contact_bumpers(self.obstacles, wt, pose, fp, reach=CONTACT_REACH)
            v = w.true_velocity[0]
            if bool(front) != bool(rear):
                self._contact_side = 1 if front else -1
            else:
                self._contact_side = 1 if v >= 0 else -1
            self.contacts += 1
            self.contact_events.append((t, pose[0], pose[1]))
            self.log(f"contact: collision at ({pose[0]:+.3f}, {pose[1]:+.3f}) m, "
                     f"{'front' if self._contact_side > 0 else 'rear'}, {v:+.2f} m/s: vehicle stopped")
            w.emergency_stop()
            w.set_stall(True, True)  # the obstacle holds it: it stops where it hit, not after braking
            self._contact_stall = True
        self.contact = True

    _contact_side = 1  #: +1 the contact is ahead, -1 behind
    _contact_stall = False  #: the wheels are held by the obstacle (released when it drives away)

    def _distance_sensor(self, p: _Peer, t: float) -> Any:
        s = self.sensors
        assert s is not None and s.rangefinder is not None
        x, y, h = s.rangefinder
        lo, hi = s.rangefinder_range
        pose = tuple(self.world.true_pose)
        r = sn.beam_range(self.obstacles, self.world.time, pose, (x, y, math.radians(h)),
                          math.radians(s.rangefinder_fov_deg), lo, hi, s.noise_std, self._rng, rays=3)
        min_cm, max_cm = round(lo * 100), round(hi * 100)
        cm = max_cm + 1 if r >= hi else max(0, min(max_cm, round(r * 100)))
        orientation = round(((-h) % 360.0) / 45.0) % 8  # MAV_SENSOR_ROTATION_YAW_*: clockwise, 45° steps
        cov = min(254, round((s.noise_std * 100) ** 2))
        self.ranges_sent += 1
        quality = 100 if cm <= max_cm else 0
        return p.mav.distance_sensor_encode(
            int(t * 1000) & 0xFFFFFFFF, min_cm, max_cm, cm, mavlink.MAV_DISTANCE_SENSOR_LASER,
            s.rangefinder_id, orientation, cov, math.radians(s.rangefinder_fov_deg), 0.0, (0, 0, 0, 0),
            quality)

    def _scan(self, t: float) -> None:
        """The proximity bridge's OBSTACLE_DISTANCE, when due, to every client."""
        s = self.sensors
        if s is None or s.scan_fov_deg <= 0 or t < self._next_scan:
            return
        self._next_scan = max(self._next_scan + 1.0 / s.scan_rate, t)
        if not any(p.link.has_client for p in self._peers):
            return
        inc = s.scan_increment_deg
        n = min(72, int(round(s.scan_fov_deg / inc)) + (0 if s.scan_fov_deg >= 360.0 else 1))
        offset = -0.5 * s.scan_fov_deg if s.scan_fov_deg < 360.0 else 0.0
        bearings = [-math.radians(offset + j * inc) for j in range(n)]  # clockwise → counter-clockwise
        lo, hi = s.scan_range
        rs = sn.scan(self.obstacles, self.world.time, tuple(self.world.true_pose), s.scan_origin, bearings,
                     math.radians(inc), lo, hi, s.noise_std, self._rng)
        min_cm, max_cm = round(lo * 100), round(hi * 100)
        dist = [max_cm + 1 if r >= hi else max(0, min(max_cm, round(r * 100))) for r in rs]
        dist += [UINT16_MAX] * (72 - len(dist))  # where the lidar does not look
        self.scans_sent += 1
        for p in self._peers:
            if p.link.has_client:
                self._send(p, p.prox.obstacle_distance_encode(
                    int(t * 1e6), mavlink.MAV_DISTANCE_SENSOR_LASER, dist, int(round(inc)), min_cm, max_cm,
                    float(inc), float(offset), mavlink.MAV_FRAME_BODY_FRD), p.prox)

    def _setpoint(self, m: Any, t: float) -> None:
        self.setpoints.append((t, self.mode, self.armed, float(m.vx), float(m.yaw_rate)))
        if self.mode != GUIDED or not self.ready:
            return  # silently ignored, as ArduPilot does
        if m.coordinate_frame not in ALLOWED_FRAMES:
            return
        mask = m.type_mask
        if mask & ACC_IGNORE != ACC_IGNORE:
            self._text(6, "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask")
            return
        body = m.coordinate_frame in BODY_FRAMES
        yaw = self._yaw_ned()
        pos_ok = mask & POS_IGNORE != POS_IGNORE
        vel_ok = mask & VEL_IGNORE != VEL_IGNORE
        yaw_ok = not mask & YAW_IGNORE
        rate_ok = not mask & YAW_RATE_IGNORE
        if pos_ok:
            x, y = m.x, m.y
            if body:
                x, y = x * math.cos(yaw) - y * math.sin(yaw), x * math.sin(yaw) + y * math.cos(yaw)
            if m.coordinate_frame != 1:
                ox, oy, _ = self.world.odometry()
                x, y = x + ox, y - oy
            self._sub, self._target = "position", (x, y)
        elif vel_ok:
            speed = min(math.hypot(m.vx, m.vy), self.wp_speed)
            direction = -1.0 if (m.vx < 0 and (yaw_ok or rate_ok)) else 1.0
            if rate_ok:
                rate = max(-self.max_turn_rate, min(self.max_turn_rate, m.yaw_rate))
                self._sub, self._target = "turn_rate_speed", (direction * speed, rate)
            elif yaw_ok:
                heading = wrap_angle(m.yaw + yaw) if body else m.yaw
                self._sub, self._target = "heading_speed", (heading, direction * speed)
            else:
                heading = math.atan2(m.vy, m.vx) + (yaw if body else 0.0)
                self._sub, self._target = "heading_speed", (wrap_angle(heading), speed)
        elif rate_ok:
            rate = max(-self.max_turn_rate, min(self.max_turn_rate, m.yaw_rate))
            self._sub, self._target = "turn_rate_speed", (0.0, rate)
        elif yaw_ok:
            heading = wrap_angle(m.yaw + yaw) if body else m.yaw
            self._sub, self._target = "heading_speed", (heading, 0.0)
        else:
            return
        self._last_target = t

    def _attitude_target(self, m: Any, t: float) -> None:
        """SET_ATTITUDE_TARGET as Rover takes it: thrust in [-1, 1] × WP_SPEED, body yaw rate (FRD,
        clockwise) unless its ignore bit (4) is set, else the quaternion's yaw as a heading."""
        if self.mode != GUIDED or m.type_mask & 64:  # THROTTLE_IGNORE
            return
        speed = max(-1.0, min(1.0, m.thrust)) * self.wp_speed
        if m.type_mask & 4:
            w, x, y, z = m.q
            heading = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            self._sub, self._target = "heading_speed", (heading, speed)
        else:
            rate = max(-self.max_turn_rate, min(self.max_turn_rate, m.body_yaw_rate))
            self._sub, self._target = "turn_rate_speed", (speed, rate)
        self._last_target = t

    # ------------------------------------------------------------------ messages in
    def _receive(self, p: _Peer, data: bytes) -> None:
        try:
            msgs = p.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            p.rx_errors += 1
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                p.rx_errors += 1
                continue
            with self._lock:  # counted and handled at once: a count seen means the message was handled
                p.frames += 1
                self._handle(p, m, self._now())

    def _for_us(self, m: Any) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, 1) and tc in (0, 1)

    def _handle(self, p: _Peer, m: Any, t: float) -> None:
        typ = m.get_type()
        if typ == "HEARTBEAT":
            if m.get_srcSystem() == self.gcs_sysid:
                self._gcs_last_hb = t
                if self.failsafe:
                    self.failsafe = False
                    self._text(6, "GCS Failsafe Cleared")
        elif typ == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(m):
                self._setpoint(m, t)
        elif typ == "SET_ATTITUDE_TARGET":
            if self._for_us(m):
                self._attitude_target(m, t)
        elif typ in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(m):
                return
            if typ == "COMMAND_LONG":
                params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            result = self._command(p, m.command, params, t)
            self._ack(p, m, m.command, result)
        elif typ == "SET_MODE":
            if m.target_system not in (0, 1):
                return
            result = self._do_set_mode(m.base_mode, m.custom_mode, t)
            self._ack(p, m, mavlink.MAVLINK_MSG_ID_SET_MODE, result)
        elif typ == "REQUEST_DATA_STREAM":
            if m.target_system not in (0, 1):
                return
            ids = DATA_STREAM_GROUPS.get(m.req_stream_id, ())
            hz = float(m.req_message_rate) if m.start_stop else 0.0
            for i in ids:
                p.rates[i] = hz

    def _command(self, p: _Peer, cmd: int, prm: tuple[float, ...], t: float) -> int:
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(int(prm[0]), int(prm[1]), t)
        if cmd == MAV_CMD_RUN_PREARM_CHECKS:
            if self.armed:
                return MAV_RESULT_TEMPORARILY_REJECTED
            for reason in self._failing_checks(t, self.mode):
                self._text(2, f"PreArm: {reason}")
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if prm[0] == 1.0:
                return self._arm(int(prm[1]) in FORCE_ARM, t)
            if prm[0] == 0.0:
                self._disarm("command")
                return MAV_RESULT_ACCEPTED
            return MAV_RESULT_FAILED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(prm[0]), prm[1]
            if msg_id not in STREAMABLE:
                self._text(6, f"No ap_message for mavlink id ({msg_id})")
                return MAV_RESULT_DENIED
            if interval < -1 or prm[2] != 0:
                return MAV_RESULT_FAILED
            if interval == 0:
                p.rates.pop(msg_id, None)
            elif interval == -1:
                p.rates[msg_id] = 0.0
            else:
                p.rates[msg_id] = 1e6 / interval
            p.next_due[msg_id] = t
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(prm[0])
            if msg_id == MSG_AUTOPILOT_VERSION:
                self._send(p, self._autopilot_version(p))
                return MAV_RESULT_ACCEPTED
            if msg_id not in STREAMABLE:
                self._text(6, f"No ap_message for mavlink id ({msg_id})")
                return MAV_RESULT_DENIED
            self._send(p, self._telemetry(p, msg_id, t))
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(p, self._autopilot_version(p))
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def _do_set_mode(self, base_mode: int, custom_mode: int, t: float) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        return MAV_RESULT_ACCEPTED if self._set_mode(custom_mode, "gcs") else MAV_RESULT_FAILED

    def _set_mode(self, mode: int, who: str) -> bool:
        """Change the mode (``who``: gcs, pilot, failsafe, boot); a change is announced at once with a
        heartbeat to every client, as ArduPilot's ``set_mode`` does."""
        if mode not in SETTABLE:
            self._text(4, "Flight mode change failed")
            return False
        if self.armed and mode in NEEDS_POSITION and not self.ready:
            self._text(4, "Flight mode change failed")
            return False
        if mode != self.mode:
            self.mode_changes.append((self._now(), self.mode, mode, who))
            self.mode = mode
            self._sub, self._target = "stop", ()
            self.world.stop()
            self._broadcast(self._heartbeat)
        return True

    def _arm(self, force: bool, t: float) -> int:
        if self.armed:
            return MAV_RESULT_ACCEPTED
        if not force:
            failing = self._failing_checks(t, self.mode)
            self._arm_attempts += 1
            if failing:
                for reason in failing:  # ArduPilot reports every failing check, then refuses
                    self._text(2, f"Arm: {reason}")
                return MAV_RESULT_FAILED
        self.armed = True
        self.arm_events.append((t, self.mode))
        self._text(6, "Throttle armed")
        return MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        if self.armed:
            self._text(6, "Throttle disarmed")
        self.armed = False
        self._sub, self._target = "stop", ()
        self.world.emergency_stop()

    # ------------------------------------------------------------------ messages out
    def _send(self, p: _Peer, msg: Any, mav: Any = None) -> None:
        try:
            p.link.send(msg.pack(p.mav if mav is None else mav))
        except Exception as exc:  # a message must never kill the loop
            self.log(f"cannot send {msg.get_type()}: {exc!r}")

    def _broadcast(self, msg_fn) -> None:
        for p in self._peers:
            if p.link.has_client:
                self._send(p, msg_fn(p))

    def _ack(self, p: _Peer, m: Any, command: int, result: int) -> None:
        self.acks.append((command, result))
        ack = p.mav.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self._send(p, ack)

    def _text(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        raw = text.encode()
        if len(raw) <= 50:
            self._broadcast(lambda p: p.mav.statustext_encode(severity, raw))
            return
        self._statustext_id = (self._statustext_id % 65535) + 1
        sid = self._statustext_id
        for k in range(0, len(raw), 50):
            chunk = raw[k : k + 50]
            self._broadcast(lambda p, c=chunk, n=k // 50: p.mav.statustext_encode(severity, c, sid, n))

    def _heartbeat(self, p: _Peer) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode == GUIDED:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            state = mavlink.MAV_STATE_CRITICAL
        elif self.armed:
            state = mavlink.MAV_STATE_ACTIVE
        elif self.ready:
            state = mavlink.MAV_STATE_STANDBY
        else:
            state = mavlink.MAV_STATE_BOOT
        return p.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      base, self.mode, state)

    def _telemetry(self, p: _Peer, msg_id: int, t: float) -> Any:
        ms = int(t * 1000) & 0xFFFFFFFF
        if msg_id == MSG_HEARTBEAT:
            return self._heartbeat(p)
        if msg_id == MSG_LOCAL_POSITION_NED:
            ox, oy, oth = self.world.odometry()
            v, _ = self.world.odometry_velocity
            return p.mav.local_position_ned_encode(ms, ox, -oy, 0.0, v * math.cos(oth), -v * math.sin(oth),
                                                   0.0)
        if msg_id == MSG_ATTITUDE:
            _, _, oth = self.world.odometry()
            _, w = self.world.odometry_velocity
            return p.mav.attitude_encode(ms, 0.0, 0.0, wrap_angle(-oth), 0.0, 0.0, -w)
        remaining = 90
        if msg_id == MSG_SYS_STATUS:
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
                       | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
                       | AHRS_BIT | PREARM_CHECK_BIT)
            health = sensors
            if not self.ready:
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            if t < self.boot.manual_arm_s:
                health &= ~AHRS_BIT
            if not self.armed and self._failing_checks(t, self.mode):
                health &= ~PREARM_CHECK_BIT  # ArduPilot: the checks of the mode it is in, passed or not
            return p.mav.sys_status_encode(sensors, sensors, health, 0, int(self.battery_v * 1000), -1,
                                           remaining, 0, 0, 0, 0, 0, 0)
        if msg_id == MSG_EKF_STATUS_REPORT:
            if not self._booted:
                flags, pos_var = EKF_BOOTING, 0.0
            elif not self.ready:
                flags, pos_var = EKF_NO_POSITION, 1.0
            else:
                flags, pos_var = EKF_POSITION, 0.05
            return p.mav.ekf_status_report_encode(flags, 0.05, pos_var, 0.05, 0.02, 0.0)
        if msg_id == MSG_GPS_RAW_INT:
            fix, sats = self._gps_fix(t)
            lat, lon = (int(HOME[0] * 1e7), int(HOME[1] * 1e7)) if fix >= 2 else (0, 0)
            eph = 121 if fix >= 2 else 65535
            return p.mav.gps_raw_int_encode(int(t * 1e6), fix, lat, lon, 0, eph, eph, 0, 65535, sats)
        if msg_id == MSG_DISTANCE_SENSOR:
            return self._distance_sensor(p, t)
        if msg_id == MSG_BATTERY_STATUS:
            cells = [int(self.battery_v * 1000)] + [65535] * 9
            return p.mav.battery_status_encode(0, 0, 0, 32767, cells, -1, -1, -1, remaining)
        raise ValueError(f"fake rover: no telemetry for message id {msg_id}")

    def _autopilot_version(self, p: _Peer) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
        return p.mav.autopilot_version_encode(caps, (4 << 24) | (7 << 16), 0, 0, 0, [0] * 8, [0] * 8,
                                              [0] * 8, 0, 0, 1)
