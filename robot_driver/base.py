"""The interface every base implements, and the values it reports, in SI units.

Frames and signs (REP 103): odometry pose (x, y, theta) in metres and radians in the base's odometry
frame (x forward at start, y left, theta counter-clockwise); commands u1 (forward speed, m/s) and u2
(yaw rate, rad/s, positive counter-clockwise seen from above). Protocol units (mm, mm/s, ARCOS angle
units, deg/s, MAVLink's FRD body frame with clockwise yaw rate) exist only inside the protocol modules.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field


class BaseError(RuntimeError):
    """A base could not be reached or spoke something unexpected; the message says what and where."""


class BaseDisconnected(BaseError):
    """The link to the base was lost (port gone, socket closed, no data for too long)."""


@dataclass(frozen=True)
class BaseInfo:
    """What a base says about itself on connection."""

    protocol: str  #: "arcos" or "mavlink"
    name: str  #: robot name (ARCOS SYNC2 name; MAVLink: "sys<id>")
    robot_class: str  #: ARCOS class ("Pioneer"); MAVLink: vehicle type ("GROUND_ROVER")
    subclass: str  #: ARCOS subclass ("p3dx"); MAVLink: autopilot ("ARDUPILOTMEGA")
    firmware: str = ""  #: firmware strings when the base offers them


@dataclass(frozen=True)
class Odometry:
    """Pose and velocity from the base's own odometry (never ground truth)."""

    stamp_ns: int  #: receive time, ns since the Unix epoch
    x: float  #: m
    y: float  #: m
    theta: float  #: rad, wrapped to (-pi, pi]
    v: float  #: forward speed, m/s
    w: float  #: yaw rate, rad/s, counter-clockwise positive


@dataclass(frozen=True)
class BaseStatus:
    """Health of the base. Fields a protocol does not report keep their defaults."""

    stamp_ns: int
    connected: bool = True
    battery_v: float = float("nan")  #: V
    motors_enabled: bool = False  #: ARCOS motors enabled / MAVLink armed
    stall_left: bool = False
    stall_right: bool = False
    bumpers_front: int = 0  #: bit mask
    bumpers_rear: int = 0  #: bit mask
    estop_pressed: bool = False  #: the robot's own STOP button
    mode: str = ""  #: MAVLink flight mode name ("GUIDED", "HOLD"); ARCOS: ""
    ready: bool = False  #: the base accepts velocity commands now
    faults: tuple[str, ...] = field(default_factory=tuple)  #: human-readable, e.g. "left in HOLD"
    ledge_ir: int = 0  #: ledge (cliff) IR bits that see a drop (ARCOS FLAGS bits 7-8), 0 when none


@dataclass(frozen=True)
class RangeReading:
    """One range reading as the base reported it (not yet checked: the guard counts bad ones).

    ``sensor`` is the index in the base configuration's ``sensors.specs``; ``range`` in m (NaN when the
    packet carried a value that is not a number); ``mono`` the receive time on the base's clock
    (``clock.monotonic()`` s: the guard ages readings by it), ``stamp_ns`` the same as ns since the epoch.
    """

    sensor: int
    range: float  #: m
    mono: float  #: s, the base's clock.monotonic()
    stamp_ns: int  #: ns since the Unix epoch


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits of a base, applied by the driver last."""

    max_v: float  #: m/s
    max_w: float  #: rad/s
    max_acc_v: float  #: m/s^2
    max_acc_w: float  #: rad/s^2


class Base(abc.ABC):
    """A connected mobile base. Not thread-safe: one loop owns it.

    Lifecycle: ``connect()`` → repeated ``send_velocity`` / ``poll`` → ``stop()`` → ``close()``.
    Every method raises :class:`BaseError` (or :class:`BaseDisconnected`) with a message that names the
    port and what was expected; none of them blocks longer than its timeout.
    """

    @abc.abstractmethod
    def connect(self, timeout: float = 10.0) -> BaseInfo:
        """Open the link, handshake, make the base ready to take velocity commands (motors enabled /
        GUIDED and armed), starting at zero velocity."""

    @abc.abstractmethod
    def send_velocity(self, u1: float, u2: float) -> None:
        """Command forward speed u1 (m/s) and yaw rate u2 (rad/s, CCW positive). Already limited by the
        caller; the protocol quantises. Also serves as keep-alive."""

    @abc.abstractmethod
    def poll(self, timeout: float = 0.0) -> bool:
        """Read what the base sent (up to ``timeout`` s); True if new odometry arrived."""

    @property
    @abc.abstractmethod
    def odometry(self) -> Odometry | None:
        """The latest odometry, or None before the first."""

    @property
    @abc.abstractmethod
    def status(self) -> BaseStatus:
        """The latest status."""

    @property
    @abc.abstractmethod
    def keepalive_period(self) -> float:
        """The longest the caller may wait between two sends (s)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Zero velocity now (normal stop)."""

    @abc.abstractmethod
    def estop(self) -> None:
        """Emergency stop: ARCOS E_STOP, MAVLink disarm."""

    @abc.abstractmethod
    def close(self) -> None:
        """Clean stop and disconnect (ARCOS: zero velocity, ENABLE 0, CLOSE; MAVLink: stop, disarm).
        Safe to call twice and after a lost link."""

    def take_ranges(self) -> list[RangeReading]:
        """The range readings that arrived since the last call (and forget them). Bases without range
        sensors return none."""
        return []

    @property
    def sensor_errors(self) -> int:
        """Sensor values or packets the base could not decode (unknown sonar number, malformed packet):
        counted, never passed on."""
        return 0

    def __enter__(self) -> Base:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
