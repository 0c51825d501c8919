"""Every message that crosses the bus, with its ROS 2 definition and its CDR encoding.

A message is a frozen dataclass in SI units with two fields every type has:

* ``stamp`` — int, ns since the Unix epoch: the time the content refers to (frame time for frames and
  measurements, send time for commands, sample time for odometry and ground truth);
* ``seq`` — int, the publisher's counter for this topic, starting at 0.

On the bus and in the log a message is the CDR encoding (little endian, ROS 2 ``cdr``) of its ROS 2
definition, so a log opens in Foxglove, PlotJuggler or ROS 2 tools without a plug-in. Standard types are
used where ROS 2 has one: ``geometry_msgs/msg/TwistStamped`` (velocity command),
``nav_msgs/msg/Odometry`` (base odometry), ``sensor_msgs/msg/CompressedImage`` (frames); the others are
``omniservo/msg/*`` and carry ``std_msgs/Header`` plus an explicit ``uint64 seq``. A standard type has no
place for ``seq``: it travels in the bus envelope (:func:`envelope`) and in the MCAP record's ``sequence``,
and :func:`decode` takes it as an argument.

Frames: ``frame_id`` strings name them. ``goal`` = the world frame of the paper (goal robot pose
q_d = (0, 0, pi/2)); ``base_link`` = robot body (REP 103: x forward, y left, z up); ``odom`` = the
base's own odometry frame; ``omnicam`` = the camera (Mei sphere frame, z down the mirror axis).

Usage::

    cmd = VelocityCommand(stamp=now_ns(), seq=3, u1=0.2, u2=-0.1)
    data = encode(cmd)                       # bytes on the bus
    back = decode("VelocityCommand", data, seq=3)
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar


class MessageError(ValueError):
    """Bytes that are not the message they claim to be, or a field that cannot be encoded."""


def now_ns() -> int:
    """Wall clock, int ns since the Unix epoch."""
    return time.time_ns()


_SEP = "=" * 80

# ----------------------------------------------------------------------------------------------------
# ROS 2 definitions of the standard dependencies (as in ROS 2 Humble / Jazzy, comments dropped)
# ----------------------------------------------------------------------------------------------------
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_TIME = "int32 sec\nuint32 nanosec\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"
_TWIST = "Vector3 linear\nVector3 angular\n"
_POSE_COV = "Pose pose\nfloat64[36] covariance\n"
_TWIST_COV = "Twist twist\nfloat64[36] covariance\n"

_DEPS = {
    "std_msgs/Header": _HEADER,
    "builtin_interfaces/Time": _TIME,
    "geometry_msgs/Vector3": _VECTOR3,
    "geometry_msgs/Point": _POINT,
    "geometry_msgs/Quaternion": _QUATERNION,
    "geometry_msgs/Pose": _POSE,
    "geometry_msgs/Twist": _TWIST,
    "geometry_msgs/PoseWithCovariance": _POSE_COV,
    "geometry_msgs/TwistWithCovariance": _TWIST_COV,
}


def _schema(main: str, deps: list[str]) -> str:
    parts = [main]
    for d in deps:
        parts.append(f"{_SEP}\nMSG: {d}\n{_DEPS[d]}")
    return "\n".join(parts)


_MAX_STAMP = 2**31 * 1_000_000_000


def _time_fields(stamp: int) -> dict[str, int]:
    if not 0 <= stamp < _MAX_STAMP:
        raise MessageError(
            f"stamp must be ns since the Unix epoch in [0, 2^31 s) (builtin_interfaces/Time), got {stamp}"
        )
    return {"sec": int(stamp // 1_000_000_000), "nanosec": int(stamp % 1_000_000_000)}


def _header(stamp: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": _time_fields(stamp), "frame_id": frame_id}


def _stamp_of(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _yaw_quaternion(theta: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def _quaternion_yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ----------------------------------------------------------------------------------------------------
# Message types
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """Common fields. Subclasses define ``ros_type``, ``schema_text``, ``_to_ros`` and ``_from_ros``."""

    stamp: int  #: ns since the Unix epoch
    seq: int  #: publisher's counter on this topic, from 0

    ros_type: ClassVar[str] = ""
    schema_text: ClassVar[str] = ""
    has_seq_field: ClassVar[bool] = True  #: False for standard ROS types (seq only in the envelope)

    def _to_ros(self) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Message:  # pragma: no cover - abstract
        raise NotImplementedError

    def replace(self, **changes: Any) -> Message:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Frame(Message):
    """One camera image, compressed (``sensor_msgs/msg/CompressedImage``).

    ``stamp`` is the exposure time. ``data`` holds the encoded image (``format`` "jpeg" or "png"),
    ``frame_id`` names the camera.
    """

    format: str = "png"  #: "jpeg" or "png"
    data: bytes = b""  #: encoded image bytes
    frame_id: str = "omnicam"

    ros_type: ClassVar[str] = "sensor_msgs/msg/CompressedImage"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\nstring format\nuint8[] data\n",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    )
    has_seq_field: ClassVar[bool] = False

    def _to_ros(self) -> dict[str, Any]:
        return {"header": _header(self.stamp, self.frame_id), "format": self.format, "data": bytes(self.data)}

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Frame:
        return cls(
            stamp=_stamp_of(m.header),
            seq=seq,
            format=m.format,
            data=bytes(m.data),
            frame_id=m.header.frame_id,
        )


@dataclass(frozen=True)
class VelocityCommand(Message):
    """Velocity asked of the base (``geometry_msgs/msg/TwistStamped``, frame ``base_link``).

    ``u1`` forward speed (m/s, twist.linear.x), ``u2`` yaw rate (rad/s, counter-clockwise positive,
    twist.angular.z). ``stamp`` = the time of the information the command is computed from: the frame
    time of the measurement the controller used (so the driver can refuse a command computed from an old
    frame, and frame-to-wire latency is measurable), or the computation time when there was none.
    """

    u1: float = 0.0  #: m/s
    u2: float = 0.0  #: rad/s, CCW positive

    ros_type: ClassVar[str] = "geometry_msgs/msg/TwistStamped"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Twist", "geometry_msgs/Vector3"],
    )
    has_seq_field: ClassVar[bool] = False

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "base_link"),
            "twist": {
                "linear": {"x": self.u1, "y": 0.0, "z": 0.0},
                "angular": {"x": 0.0, "y": 0.0, "z": self.u2},
            },
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> VelocityCommand:
        return cls(
            stamp=_stamp_of(m.header), seq=seq, u1=float(m.twist.linear.x), u2=float(m.twist.angular.z)
        )


@dataclass(frozen=True)
class Odometry(Message):
    """The base's own odometry (``nav_msgs/msg/Odometry``, pose in ``odom``, twist in ``base_link``).

    ``x``, ``y`` in m, ``theta`` in rad (CCW from the odometry x axis), ``v`` forward speed m/s,
    ``w`` yaw rate rad/s CCW positive. Never ground truth.
    """

    x: float = 0.0  #: m
    y: float = 0.0  #: m
    theta: float = 0.0  #: rad
    v: float = 0.0  #: m/s
    w: float = 0.0  #: rad/s

    ros_type: ClassVar[str] = "nav_msgs/msg/Odometry"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n",
        [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ],
    )
    has_seq_field: ClassVar[bool] = False

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "odom"),
            "child_frame_id": "base_link",
            "pose": {
                "pose": {
                    "position": {"x": self.x, "y": self.y, "z": 0.0},
                    "orientation": _yaw_quaternion(self.theta),
                },
                "covariance": [0.0] * 36,
            },
            "twist": {
                "twist": {
                    "linear": {"x": self.v, "y": 0.0, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": self.w},
                },
                "covariance": [0.0] * 36,
            },
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Odometry:
        p = m.pose.pose
        return cls(
            stamp=_stamp_of(m.header),
            seq=seq,
            x=float(p.position.x),
            y=float(p.position.y),
            theta=_quaternion_yaw(p.orientation),
            v=float(m.twist.twist.linear.x),
            w=float(m.twist.twist.angular.z),
        )


_CUSTOM_DEPS = ["std_msgs/Header", "builtin_interfaces/Time"]


@dataclass(frozen=True)
class EpipolarMeasurement(Message):
    """What the vision process measured on one frame (``omniservo/msg/EpipolarMeasurement``).

    ``stamp`` = the frame's time. Outputs by their geometric meaning: ``y1``, ``y2`` in rad (see the
    project conventions). ``e_goal``: unit epipole in the goal body frame pointing from the goal to the
    current position; ``e_current``: unit epipole in the current body frame pointing to the goal.
    ``s``: robust mean arc length of the features on their epipolar great circles (rad on the sphere),
    ``s_px`` the same in pixels. ``quality`` is one of "good", "short_baseline", "too_few_features",
    "lost". ``latency_s``: from frame time to the end of processing (s). Matched features as pixel
    coordinates (px, same order in both lists): ``goal_uv`` in the goal image, ``current_uv`` in the
    current image, flattened [u0, v0, u1, v1, ...]; ``inlier_mask`` 1 for RANSAC inliers.
    """

    y1: float = 0.0  #: rad
    y2: float = 0.0  #: rad
    e_goal: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: unit vector, goal body frame
    e_current: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: unit vector, current body frame
    s: float = 0.0  #: rad on the unit sphere
    s_px: float = 0.0  #: px
    inliers: int = 0
    quality: str = "lost"
    latency_s: float = 0.0  #: s
    goal_uv: tuple[float, ...] = ()  #: px, flattened pairs
    current_uv: tuple[float, ...] = ()  #: px, flattened pairs
    inlier_mask: tuple[int, ...] = ()  #: 1 = inlier, one per feature

    QUALITIES: ClassVar[tuple[str, ...]] = ("good", "short_baseline", "too_few_features", "lost")
    ros_type: ClassVar[str] = "omniservo/msg/EpipolarMeasurement"
    schema_text: ClassVar[str] = _schema(
        "# Epipolar measurement of one frame against the goal image. Angles rad, lengths px.\n"
        "std_msgs/Header header\nuint64 seq\nfloat64 y1\nfloat64 y2\n"
        "float64[3] e_goal\nfloat64[3] e_current\n"
        "float64 s\nfloat64 s_px\nuint32 inliers\nstring quality\nfloat64 latency_s\n"
        "float32[] goal_uv\nfloat32[] current_uv\nuint8[] inlier_mask\n",
        _CUSTOM_DEPS,
    )

    def __post_init__(self) -> None:
        if self.quality not in self.QUALITIES:
            raise MessageError(
                f"EpipolarMeasurement.quality: expected one of {self.QUALITIES}, got {self.quality!r}"
            )
        if len(self.goal_uv) != len(self.current_uv):
            raise MessageError(
                f"EpipolarMeasurement: goal_uv has {len(self.goal_uv)} values, "
                f"current_uv {len(self.current_uv)}"
            )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "omnicam"),
            "seq": self.seq,
            "y1": self.y1,
            "y2": self.y2,
            "e_goal": list(map(float, self.e_goal)),
            "e_current": list(map(float, self.e_current)),
            "s": self.s,
            "s_px": self.s_px,
            "inliers": int(self.inliers),
            "quality": self.quality,
            "latency_s": self.latency_s,
            "goal_uv": list(map(float, self.goal_uv)),
            "current_uv": list(map(float, self.current_uv)),
            "inlier_mask": bytes(int(b) for b in self.inlier_mask),
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> EpipolarMeasurement:
        return cls(
            stamp=_stamp_of(m.header),
            seq=int(m.seq),
            y1=m.y1,
            y2=m.y2,
            e_goal=tuple(m.e_goal),
            e_current=tuple(m.e_current),
            s=m.s,
            s_px=m.s_px,
            inliers=int(m.inliers),
            quality=m.quality,
            latency_s=m.latency_s,
            goal_uv=tuple(float(v) for v in m.goal_uv),
            current_uv=tuple(float(v) for v in m.current_uv),
            inlier_mask=tuple(bytes(m.inlier_mask)),
        )


@dataclass(frozen=True)
class ControllerState(Message):
    """The controller's state after one update (``omniservo/msg/ControllerState``).

    ``phase``: the phase machine's state name; ``y1``, ``y2`` (rad) and ``s`` (rad) as used; ``d_hat``
    the distance estimate (m); ``u1`` (m/s), ``u2`` (rad/s) the command it asked for (before the driver's
    limits); ``measurement_stamp`` (ns) of the measurement used, 0 if none; ``reason`` why the command is
    what it is ("" when nominal, e.g. "measurement stale").
    """

    phase: str = ""
    y1: float = 0.0  #: rad
    y2: float = 0.0  #: rad
    s: float = 0.0  #: rad
    d_hat: float = 0.0  #: m
    u1: float = 0.0  #: m/s
    u2: float = 0.0  #: rad/s
    measurement_stamp: int = 0  #: ns
    reason: str = ""

    ros_type: ClassVar[str] = "omniservo/msg/ControllerState"
    schema_text: ClassVar[str] = _schema(
        "# Visual servo controller state. Angles rad, distance m, speeds m/s and rad/s.\n"
        "std_msgs/Header header\nuint64 seq\nstring phase\nfloat64 y1\nfloat64 y2\nfloat64 s\nfloat64 d_hat\n"
        "float64 u1\nfloat64 u2\nint64 measurement_stamp\nstring reason\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "base_link"),
            "seq": self.seq,
            "phase": self.phase,
            "y1": self.y1,
            "y2": self.y2,
            "s": self.s,
            "d_hat": self.d_hat,
            "u1": self.u1,
            "u2": self.u2,
            "measurement_stamp": int(self.measurement_stamp),
            "reason": self.reason,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> ControllerState:
        return cls(
            stamp=_stamp_of(m.header),
            seq=int(m.seq),
            phase=m.phase,
            y1=m.y1,
            y2=m.y2,
            s=m.s,
            d_hat=m.d_hat,
            u1=m.u1,
            u2=m.u2,
            measurement_stamp=int(m.measurement_stamp),
            reason=m.reason,
        )


@dataclass(frozen=True)
class BaseStatus(Message):
    """Health of the base as the driver sees it (``omniservo/msg/BaseStatus``).

    ``battery_v`` in V (NaN when unknown); ``u1_sent`` (m/s) and ``u2_sent`` (rad/s) the velocity last
    sent to the base after limits; ``commands_sent`` the count of velocity packets written;
    ``state`` of the driver loop ("running", "timeout", "estop", "stopped").
    """

    protocol: str = ""
    connected: bool = False
    ready: bool = False
    motors_enabled: bool = False
    estop_pressed: bool = False
    stall_left: bool = False
    stall_right: bool = False
    bumpers_front: int = 0
    bumpers_rear: int = 0
    battery_v: float = float("nan")  #: V
    mode: str = ""
    state: str = ""
    u1_sent: float = 0.0  #: m/s
    u2_sent: float = 0.0  #: rad/s
    commands_sent: int = 0
    cmd_stamp: int = 0  #: ns, stamp of the velocity command last sent (its frame time, see VelocityCommand)
    cmd_sent: int = 0  #: ns, when that command's bytes were written to the base (0: never)
    faults: tuple[str, ...] = ()

    ros_type: ClassVar[str] = "omniservo/msg/BaseStatus"
    schema_text: ClassVar[str] = _schema(
        "# Base health and the last velocity sent (m/s, rad/s). battery_v in V, NaN if unknown.\n"
        "std_msgs/Header header\nuint64 seq\nstring protocol\nbool connected\nbool ready\n"
        "bool motors_enabled\n"
        "bool estop_pressed\nbool stall_left\nbool stall_right\nuint8 bumpers_front\nuint8 bumpers_rear\n"
        "float64 battery_v\nstring mode\nstring state\nfloat64 u1_sent\nfloat64 u2_sent\n"
        "uint64 commands_sent\nint64 cmd_stamp\nint64 cmd_sent\n"
        "string[] faults\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("stamp",)}
        d["faults"] = list(self.faults)
        d["header"] = _header(self.stamp, "base_link")
        return d

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> BaseStatus:
        kw = {
            f.name: getattr(m, f.name) for f in dataclasses.fields(cls) if f.name not in ("stamp", "faults")
        }
        return cls(stamp=_stamp_of(m.header), faults=tuple(m.faults), **kw)


@dataclass(frozen=True)
class GroundTruth(Message):
    """The simulated robot's true pose (``omniservo/msg/GroundTruth``), SIL only.

    Pose in the ``goal`` world frame (goal q_d = (0, 0, pi/2)): ``x``, ``y`` in m, ``theta`` rad from
    the x axis; ``v`` (m/s), ``w`` (rad/s, CCW) the true velocities; ``v_target`` (m/s), ``w_target``
    (rad/s) the velocity the drives are commanded to (0, 0 = the base has been stopped, even while it
    still decelerates).
    """

    x: float = 0.0  #: m
    y: float = 0.0  #: m
    theta: float = 0.0  #: rad
    v: float = 0.0  #: m/s
    w: float = 0.0  #: rad/s
    v_target: float = 0.0  #: m/s
    w_target: float = 0.0  #: rad/s

    ros_type: ClassVar[str] = "omniservo/msg/GroundTruth"
    schema_text: ClassVar[str] = _schema(
        "# True pose in the goal frame (m, rad) and velocities (m/s, rad/s). SIL only.\n"
        "std_msgs/Header header\nuint64 seq\nfloat64 x\nfloat64 y\nfloat64 theta\nfloat64 v\nfloat64 w\n"
        "float64 v_target\nfloat64 w_target\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "goal"),
            "seq": self.seq,
            "x": self.x,
            "y": self.y,
            "theta": self.theta,
            "v": self.v,
            "w": self.w,
            "v_target": self.v_target,
            "w_target": self.w_target,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> GroundTruth:
        return cls(
            stamp=_stamp_of(m.header),
            seq=int(m.seq),
            x=m.x,
            y=m.y,
            theta=m.theta,
            v=m.v,
            w=m.w,
            v_target=m.v_target,
            w_target=m.w_target,
        )


@dataclass(frozen=True)
class EStop(Message):
    """Emergency stop request (``omniservo/msg/EStop``): ``engage`` True stops the base (ARCOS E_STOP /
    MAVLink disarm); ``source`` names who asked and ``reason`` why."""

    engage: bool = True
    source: str = ""
    reason: str = ""

    ros_type: ClassVar[str] = "omniservo/msg/EStop"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\nuint64 seq\nbool engage\nstring source\nstring reason\n", _CUSTOM_DEPS
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, ""),
            "seq": self.seq,
            "engage": self.engage,
            "source": self.source,
            "reason": self.reason,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> EStop:
        return cls(
            stamp=_stamp_of(m.header), seq=int(m.seq), engage=bool(m.engage), source=m.source, reason=m.reason
        )


@dataclass(frozen=True)
class Log(Message):
    """One log line (``omniservo/msg/Log``): ``level`` as in Python logging (10 debug … 50 critical),
    ``node`` the process name, ``text`` the line."""

    level: int = 20
    node: str = ""
    text: str = ""

    ros_type: ClassVar[str] = "omniservo/msg/Log"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\nuint64 seq\nuint8 level\nstring node\nstring text\n", _CUSTOM_DEPS
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, ""),
            "seq": self.seq,
            "level": self.level,
            "node": self.node,
            "text": self.text,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Log:
        return cls(stamp=_stamp_of(m.header), seq=int(m.seq), level=int(m.level), node=m.node, text=m.text)


@dataclass(frozen=True)
class Heartbeat(Message):
    """A process says it is alive (``omniservo/msg/Heartbeat``), at ``period_s`` (s).

    ``state``: "starting", "running", "stopping"; ``counters``/``values`` pair names with numbers the
    process wants to report (e.g. "frames_processed").
    """

    node: str = ""
    pid: int = 0
    state: str = "running"
    period_s: float = 0.2  #: s
    counters: tuple[str, ...] = ()
    values: tuple[float, ...] = ()

    ros_type: ClassVar[str] = "omniservo/msg/Heartbeat"
    schema_text: ClassVar[str] = _schema(
        "std_msgs/Header header\nuint64 seq\nstring node\nuint32 pid\nstring state\nfloat64 period_s\n"
        "string[] counters\nfloat64[] values\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, ""),
            "seq": self.seq,
            "node": self.node,
            "pid": self.pid,
            "state": self.state,
            "period_s": self.period_s,
            "counters": list(self.counters),
            "values": [float(v) for v in self.values],
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Heartbeat:
        return cls(
            stamp=_stamp_of(m.header),
            seq=int(m.seq),
            node=m.node,
            pid=int(m.pid),
            state=m.state,
            period_s=m.period_s,
            counters=tuple(m.counters),
            values=tuple(m.values),
        )

    def counter(self, name: str, default: float = 0.0) -> float:
        return dict(zip(self.counters, self.values, strict=False)).get(name, default)


#: s: a request (:class:`ServoRestart`, :class:`SimTeleport`) stamped further than this from the receiving
#: process's clock is refused, so a log replayed on the bus cannot restart a run or move the robot.
REQUEST_MAX_AGE_S = 1.0


def request_age_s(msg: Message, now: int) -> float:
    """s between a request's stamp and ``now`` (ns); compare its absolute value with REQUEST_MAX_AGE_S."""
    return (int(now) - int(msg.stamp)) * 1e-9


@dataclass(frozen=True)
class ServoRestart(Message):
    """Ask the controller to go again toward the same goal (``omniservo/msg/ServoRestart``).

    The controller's phase machine starts afresh (phase ``start``, ``d_hat`` = ``d_hat0``), whatever phase
    it is in: "go again" after a run finished, or a new attempt after one got stuck. ``stamp`` is when it
    was asked (ns); a request stamped more than a second away from the controller's clock (a replayed log,
    a late message) is refused. ``source`` names who asked and ``reason`` why.
    """

    source: str = ""
    reason: str = ""

    ros_type: ClassVar[str] = "omniservo/msg/ServoRestart"
    schema_text: ClassVar[str] = _schema(
        "# Start the servo afresh toward the same goal.\n"
        "std_msgs/Header header\nuint64 seq\nstring source\nstring reason\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, ""),
            "seq": self.seq,
            "source": self.source,
            "reason": self.reason,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> ServoRestart:
        return cls(stamp=_stamp_of(m.header), seq=int(m.seq), source=m.source, reason=m.reason)


@dataclass(frozen=True)
class SimTeleport(Message):
    """Put the simulated robot at a pose (``omniservo/msg/SimTeleport``), SIL only.

    The simulator's equivalent of carrying the robot to a new start: the true pose becomes ``x``, ``y``
    (m) and ``theta`` (rad from the x axis) in the ``goal`` world frame (goal q_d = (0, 0, pi/2)); the
    wheels do not turn, so the base's odometry does not move. Only the SIL base process listens; it
    refuses a pose that is not free floor and a request stamped more than a second away from its clock.
    ``source`` names who asked and ``reason`` why.
    """

    x: float = 0.0  #: m
    y: float = 0.0  #: m
    theta: float = 0.0  #: rad
    source: str = ""
    reason: str = ""

    ros_type: ClassVar[str] = "omniservo/msg/SimTeleport"
    schema_text: ClassVar[str] = _schema(
        "# Place the simulated robot at a pose in the goal frame (m, rad). SIL only.\n"
        "std_msgs/Header header\nuint64 seq\nfloat64 x\nfloat64 y\nfloat64 theta\nstring source\n"
        "string reason\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp, "goal"),
            "seq": self.seq,
            "x": self.x,
            "y": self.y,
            "theta": self.theta,
            "source": self.source,
            "reason": self.reason,
        }

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> SimTeleport:
        return cls(stamp=_stamp_of(m.header), seq=int(m.seq), x=m.x, y=m.y, theta=m.theta, source=m.source,
                   reason=m.reason)


@dataclass(frozen=True)
class Range(Message):
    """One range reading of one sensor (``sensor_msgs/msg/Range``), as the base reported it.

    ``frame_id`` names the sensor (``sonar3``, ``rangefinder0``: its position and heading are in the
    base configuration recorded with the run); ``radiation_type`` 0 ultrasound (sonar), 1 infrared (a
    laser or IR rangefinder); ``field_of_view`` rad (full beam), ``min_range``, ``max_range``, ``range``
    in m (``range`` >= ``max_range``: no echo). ``stamp`` = receive time. One message per reading, on
    ``base/range/<sensor>``: a Pioneer's sonars arrive a few per SIP, each with its own time and from
    its own place on the ring, so they are not one evenly spaced scan from one origin (a LaserScan).
    """

    frame_id: str = ""
    radiation_type: int = 0
    field_of_view: float = 0.0  #: rad
    min_range: float = 0.0  #: m
    max_range: float = 0.0  #: m
    range: float = 0.0  #: m

    ros_type: ClassVar[str] = "sensor_msgs/msg/Range"
    schema_text: ClassVar[str] = _schema(
        "uint8 ULTRASOUND=0\nuint8 INFRARED=1\nstd_msgs/Header header\nuint8 radiation_type\n"
        "float32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\n",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    )
    has_seq_field: ClassVar[bool] = False

    def _to_ros(self) -> dict[str, Any]:
        return {"header": _header(self.stamp, self.frame_id), "radiation_type": int(self.radiation_type),
                "field_of_view": float(self.field_of_view), "min_range": float(self.min_range),
                "max_range": float(self.max_range), "range": float(self.range)}

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> Range:
        return cls(stamp=_stamp_of(m.header), seq=seq, frame_id=m.header.frame_id,
                   radiation_type=int(m.radiation_type), field_of_view=float(m.field_of_view),
                   min_range=float(m.min_range), max_range=float(m.max_range), range=float(m.range))


@dataclass(frozen=True)
class GuardState(Message):
    """The driver's obstacle guard (``omniservo/msg/GuardState``), at 10 Hz and on every change.

    ``state``: "free", "slowing", "stopped", "latched" (a bumper hit, until cleared), or "off" (switched
    off); ``reason`` why; ``nearest_m`` the smallest clearance between the footprint and an obstacle
    point (m, inf when none), ``nearest_bearing`` its bearing (rad, body frame); ``u1_in``/``u2_in`` the
    command asked, ``u1_out``/``u2_out`` what the guard allowed (m/s, rad/s), ``scale`` 0..1;
    ``readings`` valid readings taken, ``invalid`` readings and packets counted and ignored, ``stale``
    the sensors without a reading for the guard's sensor_timeout.
    """

    state: str = ""
    reason: str = ""
    nearest_m: float = math.inf
    nearest_bearing: float = 0.0  #: rad (NaN from the driver when there is no obstacle)
    u1_in: float = 0.0
    u2_in: float = 0.0
    u1_out: float = 0.0
    u2_out: float = 0.0
    scale: float = 1.0
    readings: int = 0
    invalid: int = 0
    stale: tuple[str, ...] = ()

    ros_type: ClassVar[str] = "omniservo/msg/GuardState"
    schema_text: ClassVar[str] = _schema(
        "# The obstacle guard: state, why, nearest obstacle (m, rad), command in and out (m/s, rad/s).\n"
        "std_msgs/Header header\nuint64 seq\nstring state\nstring reason\nfloat64 nearest_m\n"
        "float64 nearest_bearing\nfloat64 u1_in\nfloat64 u2_in\nfloat64 u1_out\nfloat64 u2_out\n"
        "float64 scale\nuint64 readings\nuint64 invalid\nstring[] stale\n",
        _CUSTOM_DEPS,
    )

    def _to_ros(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "stamp"}
        d["stale"] = list(self.stale)
        d["header"] = _header(self.stamp, "base_link")
        return d

    @classmethod
    def _from_ros(cls, m: Any, seq: int) -> GuardState:
        kw = {f.name: getattr(m, f.name) for f in dataclasses.fields(cls) if f.name not in ("stamp", "stale")}
        return cls(stamp=_stamp_of(m.header), stale=tuple(m.stale), **kw)


#: Every message type by its short name.
TYPES: dict[str, type[Message]] = {
    c.__name__: c
    for c in (
        Frame,
        VelocityCommand,
        Odometry,
        EpipolarMeasurement,
        ControllerState,
        BaseStatus,
        GroundTruth,
        EStop,
        Log,
        Heartbeat,
        ServoRestart,
        SimTeleport,
        Range,
        GuardState,
    )
}
_BY_ROS = {c.ros_type: c for c in TYPES.values()}

#: The topics of a run (relative to ``omniservo/<run_id>/``) and their type.
TOPICS: dict[str, str] = {
    "camera/image": "Frame",
    "vision/measurement": "EpipolarMeasurement",
    "controller/cmd_vel": "VelocityCommand",
    "controller/state": "ControllerState",
    "base/odom": "Odometry",
    "base/status": "BaseStatus",
    "sim/ground_truth": "GroundTruth",
    "estop": "EStop",
    "log": "Log",
    "heartbeat": "Heartbeat",  # heartbeat/<node>
    "controller/restart": "ServoRestart",
    "sim/teleport": "SimTeleport",
    "base/range": "Range",  # base/range/<sensor>: one reading of one range sensor
    "guard/state": "GuardState",
}


def topic_type(topic: str) -> type[Message]:
    """The message type of a topic (``heartbeat/<node>`` → Heartbeat). Raises naming the topic."""
    name = TOPICS.get(topic) or TOPICS.get(topic.split("/", 1)[0]) or TOPICS.get(topic.rsplit("/", 1)[0])
    if name is None:
        raise MessageError(f"unknown topic {topic!r}: known topics are {', '.join(sorted(TOPICS))}")
    return TYPES[name]


def type_by_name(name: str) -> type[Message]:
    """A type by short name ("Odometry") or ROS 2 name ("nav_msgs/msg/Odometry")."""
    t = TYPES.get(name) or _BY_ROS.get(name)
    if t is None:
        raise MessageError(f"unknown message type {name!r}: known are {', '.join(sorted(TYPES))}")
    return t


_ENCODERS: dict[str, Any] = {}
_DECODERS: dict[str, Any] = {}


def _codec(cls: type[Message]) -> tuple[Any, Any]:
    """The type's codec (:class:`omniservo.cdr.Codec`: the same bytes as mcap_ros2's, with primitive arrays
    in one call; tests/test_cdr.py holds it to mcap_ros2's on every type), as (encoder, decoder)."""
    codec = _ENCODERS.get(cls.ros_type)
    if codec is None:
        from omniservo.cdr import Codec

        codec = Codec(cls.ros_type, cls.schema_text)
        _ENCODERS[cls.ros_type] = _DECODERS[cls.ros_type] = codec
    return codec, codec


def encode(msg: Message) -> bytes:
    """The CDR bytes of a message (what crosses the bus and what the log holds)."""
    if msg.seq < 0:
        raise MessageError(f"{type(msg).__name__}.seq must be >= 0, got {msg.seq}")
    codec, _ = _codec(type(msg))
    try:
        return codec.encode(msg._to_ros())
    except (ValueError, TypeError, struct.error, OverflowError) as e:
        raise MessageError(f"cannot encode {type(msg).__name__}: {e}") from e


def decode(type_name: str | type[Message], data: bytes, seq: int = 0) -> Message:
    """A message from its CDR bytes. ``seq`` is used for standard types (their seq is in the envelope);
    custom types carry their own. Raises :class:`MessageError` naming the type and the length."""
    cls = type_name if isinstance(type_name, type) else type_by_name(type_name)
    _, codec = _codec(cls)
    try:
        m = codec.decode(bytes(data))
        return cls._from_ros(m, seq)
    except MessageError:
        raise
    except Exception as e:  # the CDR reader raises bare IndexError/struct.error on short input
        raise MessageError(
            f"{len(data)} bytes are not a valid {cls.ros_type} ({cls.__name__}): {type(e).__name__}: {e}"
        ) from e


# ----------------------------------------------------------------------------------------------------
# Bus envelope: seq, stamp and type travel next to the payload (a zenoh attachment)
# ----------------------------------------------------------------------------------------------------
_ENV = struct.Struct("<QQ")


def envelope(seq: int, stamp: int, type_name: str) -> bytes:
    """The attachment sent with every payload: seq (uint64), stamp (uint64 ns), the short type name."""
    return _ENV.pack(seq, stamp) + type_name.encode()


def parse_envelope(data: bytes) -> tuple[int, int, str]:
    """(seq, stamp_ns, type name) from :func:`envelope` bytes."""
    if len(data) < _ENV.size:
        raise MessageError(f"bus envelope: expected at least {_ENV.size} bytes, got {len(data)}")
    seq, stamp = _ENV.unpack_from(data)
    try:
        return seq, stamp, data[_ENV.size :].decode()
    except UnicodeDecodeError:
        n = len(data) - _ENV.size
        raise MessageError(f"bus envelope: the type name is not UTF-8 ({n} bytes)") from None


@dataclass
class SeqCounter:
    """A per-topic counter for ``seq``."""

    counts: dict[str, int] = field(default_factory=dict)

    def next(self, topic: str) -> int:
        n = self.counts.get(topic, 0)
        self.counts[topic] = n + 1
        return n
