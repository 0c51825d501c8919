"""The server side of the Pioneer ARCOS / P2OS protocol, as pure functions (bytes in, bytes out).

This is the fake Pioneer's own codec, written from the protocol facts independently of
``robot_driver`` so that one cannot hide a bug of the other.

Framing: ``FA FB COUNT DATA... CK_HI CK_LO`` with COUNT = len(DATA) + 2 and the checksum over DATA
(pairs of bytes, first byte high; an odd last byte XORed into the low byte), sent high byte first.
Integers inside DATA are little-endian. Client commands are ``cmd [argtype value]`` with argtype
0x3B (int >= 0, uint16), 0x1B (negative int, magnitude as uint16) or 0x2B (string, length byte first).

Protocol units (mm, mm/s, deg/s, 2π/4096 rad) appear only here and in the model table; callers give
and get SI values through :class:`Model`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

__all__ = [
    "ARG_INT", "ARG_NINT", "ARG_STR", "Cmd", "Command", "CommandParseError", "MODELS", "Model",
    "PacketReader", "SipFields", "checksum", "decode_command", "encode_config", "encode_sip",
    "encode_sync2", "frame", "model",
]

HEADER = b"\xfa\xfb"
MAX_COUNT = 200  #: the manual's limit on COUNT; a longer packet is ignored
ARG_INT = 0x3B
ARG_NINT = 0x1B
ARG_STR = 0x2B

SIP_STOPPED = 0x32
SIP_MOVING = 0x33
CONFIG_PAC = 0x20


class Cmd:
    """Client command numbers (ARCOS / P2OS)."""

    SYNC0 = PULSE = 0
    SYNC1 = OPEN = 1
    SYNC2 = CLOSE = 2
    POLLING = 3
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    SAY = 15
    CONFIG = 18
    ENCODER = 19
    SETRVDIR = 20
    RVEL = 21
    DCHEAD = 22
    SETRA = 23
    SONAR = 28
    STOP = 29
    DIGOUT = 30
    VEL2 = 32
    IOREQUEST = 40
    BUMPSTALL = 44
    JOYDRIVE = 47
    HOSTBAUD = 50
    E_STOP = 55
    E_STALL = 56
    GYRO = 58
    BATTERYINFO = 62


CMD_NAMES = {v: k for k, v in vars(Cmd).items() if k.isupper() and k not in ("SYNC0", "SYNC1", "SYNC2")}


def checksum(data: bytes) -> int:
    """The ARCOS checksum of DATA (id byte + arguments): 16-bit sum of big-endian pairs, odd byte XORed."""
    c = 0
    n = len(data) - (len(data) & 1)
    for i in range(0, n, 2):
        c = (c + ((data[i] << 8) | data[i + 1])) & 0xFFFF
    if len(data) & 1:
        c ^= data[-1]
    return c


def frame(data: bytes) -> bytes:
    """A whole packet on the wire for DATA (id/type byte + payload)."""
    if not 1 <= len(data) <= MAX_COUNT - 2:
        raise ValueError(f"ARCOS packet: DATA must be 1..{MAX_COUNT - 2} bytes, got {len(data)}")
    ck = checksum(data)
    return HEADER + bytes([len(data) + 2]) + data + bytes([ck >> 8, ck & 0xFF])


@dataclass
class PacketReader:
    """Incremental receiver: ``feed(bytes)`` returns the DATA of every valid packet found.

    Bytes before a header (ARIA's ``"WMS2\\r"`` modem preamble, line noise) are skipped and counted
    in ``junk``; a packet with a bad checksum or a COUNT outside 3..200 is dropped (counted in
    ``bad_checksum`` / ``bad_count``) and the search resumes one byte after its header, so a corrupted
    COUNT cannot swallow the good packets behind it.
    """

    buf: bytearray = field(default_factory=bytearray)
    junk: int = 0
    bad_checksum: int = 0
    bad_count: int = 0
    packets: int = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        self.buf += chunk
        out: list[bytes] = []
        b = self.buf
        while True:
            i = b.find(HEADER)
            if i < 0:
                # keep a trailing 0xFA: it may be the start of a header
                keep = 1 if b.endswith(b"\xfa") else 0
                self.junk += len(b) - keep
                del b[: len(b) - keep]
                return out
            if i:
                self.junk += i
                del b[:i]
            if len(b) < 3:
                return out
            count = b[2]
            if count < 3 or count > MAX_COUNT:
                self.bad_count += 1
                del b[:1]
                continue
            if len(b) < 3 + count:
                return out
            data = bytes(b[3 : 3 + count - 2])
            ck = (b[1 + count] << 8) | b[2 + count]
            if ck != checksum(data):
                self.bad_checksum += 1
                del b[:1]
                continue
            del b[: 3 + count]
            self.packets += 1
            out.append(data)

    def expire(self) -> list[bytes]:
        """Give up waiting for the rest of a partial packet (no data for a while): drop its header
        and search again in what is buffered. Returns any packets found behind it."""
        if self.buf.startswith(HEADER):
            del self.buf[:1]
            self.junk += 1
            return self.feed(b"")
        return []

    @property
    def pending(self) -> int:
        return len(self.buf)


class CommandParseError(ValueError):
    """A packet whose arguments do not follow the ARCOS argument encoding."""


@dataclass(frozen=True)
class Command:
    """One client command: its number and its argument (int, str, or None for none)."""

    cmd: int
    arg: int | str | None = None

    @property
    def name(self) -> str:
        return CMD_NAMES.get(self.cmd, f"#{self.cmd}")


def decode_command(data: bytes) -> Command:
    """Decode DATA of a client packet into a :class:`Command`.

    Raises :class:`CommandParseError` naming the byte when the argument type or length is wrong.
    """
    if not data:
        raise CommandParseError("ARCOS command: empty packet (no command byte)")
    cmd = data[0]
    if len(data) == 1:
        return Command(cmd)
    t = data[1]
    if t in (ARG_INT, ARG_NINT):
        if len(data) < 4:
            raise CommandParseError(f"ARCOS command {cmd}: int argument needs 2 bytes after type 0x{t:02X}, "
                                    f"got {len(data) - 2}")
        mag = data[2] | (data[3] << 8)
        return Command(cmd, mag if t == ARG_INT else -mag)
    if t == ARG_STR:
        if len(data) < 3 or len(data) < 3 + data[2]:
            raise CommandParseError(f"ARCOS command {cmd}: string argument shorter than its length byte")
        return Command(cmd, data[3 : 3 + data[2]].decode("latin-1"))
    raise CommandParseError(f"ARCOS command {cmd}: byte 1 is argument type 0x{t:02X}, expected 0x3B "
                            f"(int), 0x1B (negative int) or 0x2B (string)")


def vel2_wheels(arg: int) -> tuple[int, int]:
    """VEL2's argument → (left, right) signed bytes (units of Vel2Divisor mm/s). High byte = LEFT."""
    v = arg & 0xFFFF
    left = (v >> 8) & 0xFF
    right = v & 0xFF
    return (left - 256 if left > 127 else left), (right - 256 if right > 127 else right)


@dataclass(frozen=True)
class Model:
    """A Pioneer model's protocol parameters (ARIA ``params/<subclass>.p``)."""

    subclass: str
    dist_conv: float  #: mm per position unit (DistConvFactor)
    vel_conv: float  #: mm/s per velocity unit (VelConvFactor)
    angle_conv: float  #: rad per angle unit (AngleConvFactor)
    range_conv: float  #: mm per sonar unit
    vel2_divisor: float  #: mm/s per VEL2 unit
    max_velocity: float  #: mm/s, absolute
    max_rvelocity: float  #: deg/s, absolute
    sonars: int = 16


ANGLE_CONV = 2.0 * math.pi / 4096.0

MODELS: dict[str, Model] = {
    m.subclass: m
    for m in (
        Model("p2dx", 0.840, 1.0, ANGLE_CONV, 0.268, 20, 2200, 500),
        Model("p2de", 0.969, 1.0, ANGLE_CONV, 0.268, 20, 2200, 500),
        Model("p2df", 0.485, 1.0, ANGLE_CONV, 0.268, 20, 2200, 500),
        Model("p2ce", 0.826, 1.0, ANGLE_CONV, 0.268, 20, 2200, 500),
        Model("p2d8", 0.485, 1.0, ANGLE_CONV, 1.0, 20, 2200, 500),
        Model("p2d8+", 0.485, 1.0, ANGLE_CONV, 1.0, 20, 2200, 500),
        Model("p3dx", 0.485, 1.0, ANGLE_CONV, 1.0, 20, 2200, 500),
        Model("p3dx-sh", 1.0, 1.0, ANGLE_CONV, 1.0, 20, 2200, 500),
        Model("p2at", 1.32, 1.0, ANGLE_CONV, 0.268, 20, 1200, 300),
        Model("p3at", 0.465, 1.0, ANGLE_CONV, 1.0, 20, 1200, 300),
    )
}


def model(name: str) -> Model:
    """The model table entry for a subclass name (case-insensitive); ``ValueError`` lists the known ones."""
    m = MODELS.get(name.lower())
    if m is None:
        raise ValueError(f"unknown Pioneer model {name!r}; known: {', '.join(sorted(MODELS))}")
    return m


def _cstr(s: str) -> bytes:
    b = s.encode("latin-1")
    if b"\0" in b:
        raise ValueError(f"ARCOS string {s!r} contains a NUL byte")
    return b + b"\0"


def encode_sync2(name: str, robot_class: str, subclass: str) -> bytes:
    """DATA of the SYNC2 answer: id 2 then three NUL-terminated strings."""
    return b"\x02" + _cstr(name) + _cstr(robot_class) + _cstr(subclass)


def _s16(v: float, what: str) -> int:
    i = int(round(v))
    return max(-32768, min(32767, i))


@dataclass(frozen=True)
class SipFields:
    """One standard SIP in SI units; :func:`encode_sip` converts with the model's factors."""

    moving: bool
    x: float  #: m, odometry (wraps at 15 bits of DistConvFactor)
    y: float  #: m
    theta: float  #: rad
    v_left: float  #: m/s
    v_right: float  #: m/s
    battery_v: float = 13.0  #: V
    stall_left: bool = False
    stall_right: bool = False
    bumpers_front: int = 0  #: 7-bit mask
    bumpers_rear: int = 0  #: 7-bit mask
    motors_enabled: bool = False
    sonar_enabled: bool = False
    estop_pressed: bool = False
    sonar: tuple[tuple[int, float], ...] = ()  #: (index, range m)
    rot_vel: float = 0.0  #: rad/s, CCW
    digin: int = 0xFF


def wrap15(units: int) -> int:
    """A position counter's 15-bit roll-over."""
    return units & 0x7FFF


def encode_sip(s: SipFields, m: Model) -> bytes:
    """DATA of a standard SIP (type 0x33 moving / 0x32 stopped) with the ARCOS extensions up to
    FAULTFLAGS (ARIA reads them; P2OS clients stop after DIGOUT)."""
    xu = wrap15(int(round(s.x * 1000.0 / m.dist_conv)))
    yu = wrap15(int(round(s.y * 1000.0 / m.dist_conv)))
    th = int(round(s.theta / m.angle_conv))
    th = ((th + 2048) % 4096) - 2048
    lv = _s16(s.v_left * 1000.0 / m.vel_conv, "lvel")
    rv = _s16(s.v_right * 1000.0 / m.vel_conv, "rvel")
    batt = max(0, min(255, int(round(s.battery_v * 10.0))))
    stall = (int(s.stall_left) | ((s.bumpers_rear & 0x7F) << 1)
             | (int(s.stall_right) << 8) | ((s.bumpers_front & 0x7F) << 9))
    flags = int(s.motors_enabled) | (0x1E if s.sonar_enabled else 0) | (0x20 if s.estop_pressed else 0)
    out = bytearray([SIP_MOVING if s.moving else SIP_STOPPED])
    out += struct.pack("<HHhhhBHhHB", xu, yu, th, lv, rv, batt, stall, th, flags, 0)
    out.append(len(s.sonar))
    for idx, rng in s.sonar:
        out += struct.pack("<BH", idx, max(0, min(0xFFFF, int(round(rng * 1000.0 / m.range_conv)))))
    out += bytes([0, 0, 0, s.digin & 0xFF, 0])  # grip state, anport, analog, digin, digout
    rot = _s16(math.degrees(s.rot_vel) * 10.0, "rotvel")
    out += struct.pack("<HBhH", int(round(s.battery_v * 10.0)) & 0xFFFF, 0, rot, 0)
    return bytes(out)


@dataclass(frozen=True)
class ConfigValues:
    """Values reported in the CONFIG packet (protocol units: mm/s, deg/s, mm/s², deg/s², ms)."""

    robot_class: str = "Pioneer"
    subclass: str = "p3dx"
    serial: str = "SIM"
    name: str = "omniservo-sim"
    rot_vel_top: int = 500
    trans_vel_top: int = 2200
    rot_accel_top: int = 300
    trans_accel_top: int = 1000
    pwm_max: int = 1000
    sip_cycle_ms: int = 100
    host_baud: int = 0
    front_sonar: int = 1
    rear_sonar: int = 0
    low_battery: int = 110  #: 0.1 V
    rev_count: int = 16570
    watchdog_ms: int = 2000
    rot_vel_max: int = 300
    trans_vel_max: int = 1200
    rot_accel: int = 100
    rot_decel: int = 100
    trans_accel: int = 500
    trans_decel: int = 500
    front_bumps: int = 5
    rear_bumps: int = 5
    firmware: str = "omniservo-sim 1.0"


def encode_config(c: ConfigValues) -> bytes:
    """DATA of the CONFIG packet (type 0x20), fields in the order ARIA's config reader parses them."""
    o = bytearray([CONFIG_PAC])
    o += _cstr(c.robot_class) + _cstr(c.subclass) + _cstr(c.serial)
    o += struct.pack("<BHHHHH", 0, c.rot_vel_top, c.trans_vel_top, c.rot_accel_top, c.trans_accel_top,
                     c.pwm_max)
    o += _cstr(c.name)
    o += struct.pack("<BBBHHBHHHB", c.sip_cycle_ms, c.host_baud, 0, 0, c.front_sonar, c.rear_sonar,
                     c.low_battery, c.rev_count, c.watchdog_ms, 0)
    o += struct.pack("<HHHH", 0, 0, 0, 0)  # StallVal, StallCount, JoyVel, JoyRotVel
    o += struct.pack("<HHHH", c.rot_vel_max, c.trans_vel_max, c.rot_accel, c.rot_decel)
    o += struct.pack("<HHH", 0, 0, 0)  # RotKP, RotKV, RotKI
    o += struct.pack("<HH", c.trans_accel, c.trans_decel)
    o += struct.pack("<HHH", 0, 0, 0)  # TransKP, TransKV, TransKI
    o += struct.pack("<BBBBBBhBB", c.front_bumps, c.rear_bumps, 0, 40, 2, 0, 0, 0, 0)
    o += struct.pack("<HH", 0, 0)  # TicksMM, ShutdownVoltage
    o += _cstr(c.firmware)
    o += struct.pack("<HHB", 0, 0, 0)  # GyroCW, GyroCCW, KinematicsDelay
    return bytes(o)
