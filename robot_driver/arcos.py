"""ARCOS / P2OS client–server protocol of Pioneer robots: a pure codec (bytes in, bytes out).

Framing (both directions)::

    0xFA 0xFB COUNT DATA... CK_HI CK_LO        COUNT = len(DATA) + 2, 3 <= COUNT <= 200

DATA starts with the command number (client → server) or the packet type (server → client). Integers
inside DATA are little-endian; the checksum (:func:`checksum`) is sent high byte first. Client command
arguments are a type byte then the value: ``0x3B`` + uint16 for a value >= 0, ``0x1B`` + the magnitude
as uint16 for a negative value, ``0x2B`` + length byte + bytes for a string.

Everything here works in protocol units (mm, mm/s, deg/s, encoder and angle units); conversion to SI
happens in :mod:`robot_driver.arcos_base` with the model's conversion factors. No function here does
I/O; :class:`PacketParser` is a streaming parser that never raises on line noise.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, fields

HEADER = b"\xfa\xfb"
MAX_COUNT = 200  #: the largest COUNT a P2OS/ARCOS server accepts (manual: "Maximum 200 bytes")
MIN_COUNT = 3  #: one id byte and the two checksum bytes

INTARG = 0x3B  #: argument type: non-negative integer, uint16 LE
NINTARG = 0x1B  #: argument type: negative integer, magnitude as uint16 LE
STRARG = 0x2B  #: argument type: string, length byte then bytes

SIP_STOPPED = 0x32  #: standard SIP, motors stopped
SIP_MOVING = 0x33  #: standard SIP, robot moving
CONFIG_PACKET = 0x20  #: answer to CONFIG 1
SIP_TYPES = frozenset(range(0x30, 0x35))  #: types a client accepts as a standard SIP (p2os: 0x30–0x34)

HOSTBAUD_CODES = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}  #: HOSTBAUD argument per baud rate


class ArcosError(ValueError):
    """Bytes that are not a valid ARCOS packet / field, or a value that cannot be encoded."""


class Cmd(enum.IntEnum):
    """Client command numbers (ARIA ArCommands.h, P2OS robot_params.hpp, the Pioneer manuals)."""

    SYNC0 = 0
    PULSE = 0
    SYNC1 = 1
    OPEN = 1
    SYNC2 = 2
    CLOSE = 2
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
    RVEL = 21
    SETRA = 23
    SONAR = 28
    STOP = 29
    DIGOUT = 30
    VEL2 = 32
    IOREQUEST = 40
    BUMPSTALL = 44
    HOSTBAUD = 50
    E_STOP = 55
    BATTERYINFO = 62


# --------------------------------------------------------------------------------------------- framing


def checksum(data: bytes) -> int:
    """The ARCOS checksum of DATA (id byte + arguments): big-endian 16-bit word sum, odd byte XORed
    into the low byte."""
    c = 0
    n = len(data)
    i = 0
    while n > 1:
        c = (c + ((data[i] << 8) | data[i + 1])) & 0xFFFF
        i += 2
        n -= 2
    if n:
        c ^= data[i]
    return c


def frame(data: bytes) -> bytes:
    """Wrap DATA (id byte + arguments) into a packet: header, COUNT, DATA, checksum (high byte first)."""
    data = bytes(data)
    count = len(data) + 2
    if count < MIN_COUNT or count > MAX_COUNT:
        raise ArcosError(f"ARCOS packet DATA must be 1..{MAX_COUNT - 2} bytes, got {len(data)}")
    ck = checksum(data)
    return HEADER + bytes((count,)) + data + bytes(((ck >> 8) & 0xFF, ck & 0xFF))


def unframe(packet: bytes) -> bytes:
    """DATA of one complete packet; raises :class:`ArcosError` naming the bad byte."""
    packet = bytes(packet)
    if len(packet) < 6:
        raise ArcosError(f"ARCOS packet too short: {len(packet)} bytes, need at least 6")
    if packet[:2] != HEADER:
        raise ArcosError(f"ARCOS packet header is {packet[:2].hex(' ')}, expected fa fb")
    count = packet[2]
    if count < MIN_COUNT or count > MAX_COUNT or len(packet) != 3 + count:
        raise ArcosError(f"ARCOS COUNT byte is {count}, but the packet has {len(packet) - 3} bytes after it")
    data = packet[3:-2]
    ck = (packet[-2] << 8) | packet[-1]
    if checksum(data) != ck:
        raise ArcosError(f"ARCOS checksum is {ck:04x}, expected {checksum(data):04x}")
    return data


# ------------------------------------------------------------------------------------ client commands


@dataclass(frozen=True)
class Command:
    """A decoded client command: number and argument (None, int, or bytes for a string)."""

    cmd: int
    arg: int | bytes | None = None


def encode_int_arg(value: int) -> bytes:
    """``0x3B`` + uint16 LE for value >= 0, ``0x1B`` + |value| for value < 0 (sign-magnitude)."""
    value = int(value)
    if not -0xFFFF <= value <= 0xFFFF:
        raise ArcosError(f"ARCOS integer argument {value} out of range -65535..65535")
    if value >= 0:
        return bytes((INTARG,)) + struct.pack("<H", value)
    return bytes((NINTARG,)) + struct.pack("<H", -value)


def encode_command_data(cmd: int, arg: int | str | bytes | None = None) -> bytes:
    """DATA of a client command (no framing)."""
    if not 0 <= int(cmd) <= 255:
        raise ArcosError(f"ARCOS command number {cmd} out of range 0..255")
    head = bytes((int(cmd),))
    if arg is None:
        return head
    if isinstance(arg, bool | int):
        return head + encode_int_arg(int(arg))
    raw = arg.encode("latin-1") if isinstance(arg, str) else bytes(arg)
    if len(raw) > 195:  # command, type and length bytes + the string: at most MAX_COUNT - 2 = 198
        raise ArcosError(f"ARCOS string argument is {len(raw)} bytes, at most 195 fit in a packet")
    return head + bytes((STRARG, len(raw))) + raw


def encode_command(cmd: int, arg: int | str | bytes | None = None) -> bytes:
    """A complete client command packet."""
    return frame(encode_command_data(cmd, arg))


def decode_command_data(data: bytes) -> Command:
    """Inverse of :func:`encode_command_data`; raises :class:`ArcosError` on a malformed argument."""
    data = bytes(data)
    if not data:
        raise ArcosError("ARCOS command DATA is empty")
    cmd = data[0]
    if len(data) == 1:
        return Command(cmd)
    t = data[1]
    if t in (INTARG, NINTARG):
        if len(data) != 4:
            raise ArcosError(f"ARCOS command {cmd}: integer argument needs 2 bytes, got {len(data) - 2}")
        v = struct.unpack_from("<H", data, 2)[0]
        return Command(cmd, v if t == INTARG else -v)
    if t == STRARG:
        if len(data) < 3 or len(data) != 3 + data[2]:
            raise ArcosError(f"ARCOS command {cmd}: string length byte does not match the packet")
        return Command(cmd, data[3:])
    raise ArcosError(f"ARCOS command {cmd}: argument type byte {t:#04x}, expected 0x3b, 0x1b or 0x2b")


def sync0() -> bytes:
    return encode_command(Cmd.SYNC0)


def sync1() -> bytes:
    return encode_command(Cmd.SYNC1)


def sync2() -> bytes:
    return encode_command(Cmd.SYNC2)


def pulse() -> bytes:
    """Keep-alive (same bytes as SYNC0)."""
    return encode_command(Cmd.PULSE)


def open_(arg: int | None = 1) -> bytes:
    """OPEN; ARIA sends it with int 1, p2os without an argument (``arg=None``)."""
    return encode_command(Cmd.OPEN, arg)


def close(arg: int | None = 1) -> bytes:
    """CLOSE; ARIA sends it with int 1, p2os without an argument (``arg=None``)."""
    return encode_command(Cmd.CLOSE, arg)


def enable(on: bool) -> bytes:
    """ENABLE 1 / ENABLE 0: motors on / off."""
    return encode_command(Cmd.ENABLE, 1 if on else 0)


def _int16(name: str, value: int) -> int:
    value = int(value)
    if not -32768 <= value <= 32767:
        raise ArcosError(f"ARCOS {name} argument {value} out of range -32768..32767")
    return value


def seta(mm_s2: int) -> bytes:
    """SETA: translational acceleration (> 0) or deceleration (< 0), mm/s²."""
    return encode_command(Cmd.SETA, _int16("SETA", mm_s2))


def setv(mm_s: int) -> bytes:
    """SETV: maximum translational velocity, mm/s."""
    return encode_command(Cmd.SETV, _int16("SETV", mm_s))


def setra(deg_s2: int) -> bytes:
    """SETRA: rotational acceleration (> 0) or deceleration (< 0), deg/s²."""
    return encode_command(Cmd.SETRA, _int16("SETRA", deg_s2))


def setrv(deg_s: int) -> bytes:
    """SETRV: maximum rotational velocity, deg/s."""
    return encode_command(Cmd.SETRV, _int16("SETRV", deg_s))


def vel(mm_s: int) -> bytes:
    """VEL: translational velocity, mm/s (forward positive)."""
    return encode_command(Cmd.VEL, _int16("VEL", mm_s))


def rvel(deg_s: int) -> bytes:
    """RVEL: rotational velocity, deg/s (counter-clockwise positive)."""
    return encode_command(Cmd.RVEL, _int16("RVEL", deg_s))


def vel2_value(left: int, right: int) -> int:
    """The signed 16-bit VEL2 argument: high byte = left, low byte = right, each a signed byte in units
    of Vel2Divisor mm/s."""
    for name, v in (("left", left), ("right", right)):
        if not -128 <= int(v) <= 127:
            raise ArcosError(f"ARCOS VEL2 {name} wheel value {v} out of range -128..127")
    u = ((int(left) & 0xFF) << 8) | (int(right) & 0xFF)
    return u - 0x10000 if u & 0x8000 else u


def vel2_split(value: int) -> tuple[int, int]:
    """Inverse of :func:`vel2_value`: (left, right) signed bytes from the sign-magnitude argument."""
    u = int(value) & 0xFFFF
    left, right = u >> 8, u & 0xFF
    return (left - 256 if left > 127 else left, right - 256 if right > 127 else right)


def vel2(left: int, right: int) -> bytes:
    """VEL2: independent wheel velocities (signed bytes × Vel2Divisor mm/s)."""
    return encode_command(Cmd.VEL2, vel2_value(left, right))


def e_stop() -> bytes:
    """E_STOP: emergency stop at maximum deceleration."""
    return encode_command(Cmd.E_STOP)


def stop() -> bytes:
    """STOP: stop the robot (normal deceleration)."""
    return encode_command(Cmd.STOP)


def config_request() -> bytes:
    """CONFIG 1: ask for the CONFIG packet (type 0x20)."""
    return encode_command(Cmd.CONFIG, 1)


def sonar(on: bool) -> bytes:
    """SONAR 1 / SONAR 0."""
    return encode_command(Cmd.SONAR, 1 if on else 0)


def bumpstall(mode: int) -> bytes:
    """BUMPSTALL 0..3: 0 off, 1 front, 2 rear, 3 both bumpers stall the motors."""
    if int(mode) not in (0, 1, 2, 3):
        raise ArcosError(f"ARCOS BUMPSTALL argument {mode}, expected 0, 1, 2 or 3")
    return encode_command(Cmd.BUMPSTALL, int(mode))


def hostbaud(baud: int) -> bytes:
    """HOSTBAUD for a baud rate (9600, 19200, 38400, 57600, 115200)."""
    if int(baud) not in HOSTBAUD_CODES:
        raise ArcosError(f"ARCOS HOSTBAUD: baud {baud} not one of {sorted(HOSTBAUD_CODES)}")
    return encode_command(Cmd.HOSTBAUD, HOSTBAUD_CODES[int(baud)])


# ------------------------------------------------------------------------------------- server packets


def _cstrings(data: bytes, start: int, n: int) -> tuple[list[str], int]:
    """n NUL-terminated strings from data[start:]; a missing final NUL ends at the data's end."""
    out = []
    i = start
    for _ in range(n):
        j = data.find(b"\x00", i)
        if j < 0:
            if i > len(data):
                raise ArcosError(f"ARCOS packet {data[0]:#04x}: string {len(out) + 1} missing")
            out.append(data[i:].decode("latin-1"))
            i = len(data) + 1
        else:
            out.append(data[i:j].decode("latin-1"))
            i = j + 1
    return out, i


def decode_sync2_reply(data: bytes) -> tuple[str, str, str]:
    """(name, class, subclass) from the server's SYNC2 echo (id 2 then three NUL-terminated strings)."""
    data = bytes(data)
    if not data or data[0] != 2:
        raise ArcosError(f"ARCOS SYNC2 reply must start with id 2, got {data[:1].hex() or 'nothing'}")
    if len(data) == 1:
        return ("", "", "")
    (name, cls, sub), _ = _cstrings(data, 1, 3)
    return name, cls, sub


def encode_sync2_reply(name: str, robot_class: str, subclass: str) -> bytes:
    """DATA of a SYNC2 reply (for tests and fakes)."""
    return b"\x02" + b"".join(s.encode("latin-1") + b"\x00" for s in (name, robot_class, subclass))


@dataclass(frozen=True)
class Sip:
    """A standard server information packet, in protocol units.

    ``xpos``/``ypos`` are the 15-bit odometry counters (encoder units, × DistConvFactor → mm),
    ``thpos`` the heading (× AngleConvFactor → rad), ``lvel``/``rvel`` wheel speeds (× VelConvFactor →
    mm/s), ``battery`` tenths of a volt, ``sonars`` (index, range × RangeConvFactor → mm) pairs. The
    ARCOS extensions after DIGOUT are None when the packet stops before them.
    """

    moving: bool = False
    xpos: int = 0  #: 0..0x7FFF
    ypos: int = 0  #: 0..0x7FFF
    thpos: int = 0  #: s16
    lvel: int = 0  #: s16
    rvel: int = 0  #: s16
    battery: int = 0  #: u8, 0.1 V
    stall_bumpers: int = 0  #: u16: low byte bit0 left stall, 1-7 rear; high byte bit0 right stall, 1-7 front
    control: int = 0  #: s16
    flags: int = 0  #: u16: bit0 motors enabled, bit5 STOP button, ...
    compass: int = 0  #: u8, 2° units
    sonars: tuple[tuple[int, int], ...] = ()
    grip_state: int = 0
    anport: int = 0
    analog: int = 0
    digin: int = 0
    digout: int = 0
    battery_x10: int | None = None  #: u16, 0.1 V
    charge_state: int | None = None  #: u8
    rotvel: int | None = None  #: s16, 0.1 deg/s
    fault_flags: int | None = None  #: u16
    latvel: int | None = None  #: s16, mm/s
    temperature: int | None = None  #: s8, °C
    state_of_charge: int | None = None  #: u8, %
    uc_time: int | None = None  #: u32
    flags3: int | None = None  #: u32

    @property
    def motors_enabled(self) -> bool:
        return bool(self.flags & 0x01)

    @property
    def estop_pressed(self) -> bool:
        return bool(self.flags & 0x20)

    @property
    def stall_left(self) -> bool:
        return bool(self.stall_bumpers & 0x0001)

    @property
    def stall_right(self) -> bool:
        return bool(self.stall_bumpers & 0x0100)

    @property
    def bumpers_rear(self) -> int:
        return (self.stall_bumpers >> 1) & 0x7F

    @property
    def bumpers_front(self) -> int:
        return (self.stall_bumpers >> 9) & 0x7F


#: The ARCOS extensions after DIGOUT, in wire order, with struct codes.
SIP_EXTENSIONS: tuple[tuple[str, str], ...] = (
    ("battery_x10", "H"),
    ("charge_state", "B"),
    ("rotvel", "h"),
    ("fault_flags", "H"),
    ("latvel", "h"),
    ("temperature", "b"),
    ("state_of_charge", "B"),
    ("uc_time", "I"),
    ("flags3", "I"),
)

_SIP_HEAD = struct.Struct("<HHhhhBHhHBB")  # xpos .. sonar count (after the type byte)
_SIP_TAIL = struct.Struct("<BBBBB")


def encode_sip(sip: Sip) -> bytes:
    """DATA of a standard SIP. Extensions are written up to the last one that is not None; an earlier
    one that is None is an error (the wire format has no gaps)."""
    if not (0 <= sip.xpos <= 0x7FFF and 0 <= sip.ypos <= 0x7FFF):
        raise ArcosError(f"SIP xpos/ypos must be 15-bit (0..32767), got {sip.xpos}, {sip.ypos}")
    try:
        out = bytes((SIP_MOVING if sip.moving else SIP_STOPPED,)) + _SIP_HEAD.pack(
            sip.xpos, sip.ypos, sip.thpos, sip.lvel, sip.rvel, sip.battery, sip.stall_bumpers,
            sip.control, sip.flags, sip.compass, len(sip.sonars),
        )
        for idx, rng in sip.sonars:
            out += struct.pack("<BH", idx, rng)
        out += _SIP_TAIL.pack(sip.grip_state, sip.anport, sip.analog, sip.digin, sip.digout)
        values = [getattr(sip, name) for name, _ in SIP_EXTENSIONS]
        last = max((i for i, v in enumerate(values) if v is not None), default=-1)
        for i in range(last + 1):
            name, code = SIP_EXTENSIONS[i]
            if values[i] is None:
                raise ArcosError(f"SIP extension {name} is None but a later extension is set")
            out += struct.pack("<" + code, values[i])
    except struct.error as e:
        raise ArcosError(f"SIP field out of range: {e}") from None
    if len(out) + 2 > MAX_COUNT:
        raise ArcosError(f"SIP DATA is {len(out)} bytes, at most {MAX_COUNT - 2} fit in a packet")
    return out


def decode_sip(data: bytes) -> Sip:
    """A standard SIP from its DATA (type 0x30–0x34). Fields up to DIGOUT are required; each extension
    is read only if its bytes are all present (as ARIA does); a partial trailing field is ignored."""
    data = bytes(data)
    if not data or data[0] not in SIP_TYPES:
        raise ArcosError(f"not a standard SIP: type {data[:1].hex() or 'none'}, expected 0x30..0x34")
    need = 1 + _SIP_HEAD.size
    if len(data) < need:
        raise ArcosError(f"SIP too short: {len(data)} bytes, the fixed part needs {need + _SIP_TAIL.size}")
    x, y, th, lv, rv, bat, sb, ctl, flg, comp, nson = _SIP_HEAD.unpack_from(data, 1)
    off = need
    if len(data) < off + 3 * nson + _SIP_TAIL.size:
        raise ArcosError(
            f"SIP with {nson} sonar readings needs {off + 3 * nson + _SIP_TAIL.size} bytes, got {len(data)}"
        )
    sonars = []
    for _ in range(nson):
        sonars.append(struct.unpack_from("<BH", data, off))
        off += 3
    tail = _SIP_TAIL.unpack_from(data, off)
    off += _SIP_TAIL.size
    ext: dict[str, int] = {}
    for name, code in SIP_EXTENSIONS:
        size = struct.calcsize(code)
        if len(data) < off + size:
            break
        ext[name] = struct.unpack_from("<" + code, data, off)[0]
        off += size
    return Sip(
        moving=data[0] == SIP_MOVING, xpos=x & 0x7FFF, ypos=y & 0x7FFF, thpos=th, lvel=lv, rvel=rv,
        battery=bat, stall_bumpers=sb, control=ctl, flags=flg, compass=comp,
        sonars=tuple((int(i), int(r)) for i, r in sonars), grip_state=tail[0], anport=tail[1],
        analog=tail[2], digin=tail[3], digout=tail[4], **ext,
    )


#: Fields of the CONFIG packet (type 0x20) in wire order: (name, kind), kind "str" = NUL-terminated,
#: else a struct code. The later fields are optional: old firmware stops earlier.
CONFIG_FIELDS: tuple[tuple[str, str], ...] = (
    ("robot_type", "str"), ("subtype", "str"), ("serial", "str"), ("four_mots", "B"),
    ("rot_vel_top", "H"), ("trans_vel_top", "H"), ("rot_accel_top", "H"), ("trans_accel_top", "H"),
    ("pwm_max", "H"), ("name", "str"), ("sip_cycle", "B"), ("host_baud", "B"), ("aux1_baud", "B"),
    ("has_gripper", "H"), ("front_sonar", "H"), ("rear_sonar", "B"), ("low_battery", "H"),
    ("rev_count", "H"), ("watchdog", "H"), ("p2mpacs", "B"), ("stall_val", "H"), ("stall_count", "H"),
    ("joy_vel", "H"), ("joy_rot_vel", "H"), ("rot_vel_max", "H"), ("trans_vel_max", "H"),
    ("rot_accel", "H"), ("rot_decel", "H"), ("rot_kp", "H"), ("rot_kv", "H"), ("rot_ki", "H"),
    ("trans_accel", "H"), ("trans_decel", "H"), ("trans_kp", "H"), ("trans_kv", "H"), ("trans_ki", "H"),
    ("front_bumps", "B"), ("rear_bumps", "B"), ("charger", "B"), ("sonar_cycle", "B"),
    ("auto_baud", "B"), ("gyro_type", "B"), ("drift_factor", "h"), ("aux2_baud", "B"),
    ("aux3_baud", "B"), ("ticks_mm", "H"), ("shutdown_voltage", "H"), ("firmware_version", "str"),
    ("gyro_cw", "H"), ("gyro_ccw", "H"), ("kinematics_delay", "B"),
)


def decode_config(data: bytes) -> dict[str, int | str]:
    """The CONFIG packet's fields that are present, by name (units as the firmware reports them:
    mm/s, deg/s, mm/s², deg/s², ms for ``watchdog`` and ``sip_cycle``). Raises if DATA is not type 0x20
    or ends before the first three strings."""
    data = bytes(data)
    if not data or data[0] != CONFIG_PACKET:
        raise ArcosError(f"not a CONFIG packet: type {data[:1].hex() or 'none'}, expected 0x20")
    out: dict[str, int | str] = {}
    off = 1
    for i, (name, kind) in enumerate(CONFIG_FIELDS):
        if kind == "str":
            j = data.find(b"\x00", off)
            if j < 0:
                if i < 3:
                    raise ArcosError(f"CONFIG packet ends inside string field {name!r}")
                break
            out[name] = data[off:j].decode("latin-1")
            off = j + 1
        else:
            size = struct.calcsize(kind)
            if len(data) < off + size:
                break
            out[name] = struct.unpack_from("<" + kind, data, off)[0]
            off += size
    return out


def encode_config(values: dict[str, int | str]) -> bytes:
    """DATA of a CONFIG packet with the fields in ``values``, which must be a prefix of
    :data:`CONFIG_FIELDS` (for tests and fakes)."""
    names = [n for n, _ in CONFIG_FIELDS]
    unknown = set(values) - set(names)
    if unknown:
        raise ArcosError(f"unknown CONFIG fields: {sorted(unknown)}")
    out = bytearray((CONFIG_PACKET,))
    for name, kind in CONFIG_FIELDS[: len(values)]:
        if name not in values:
            raise ArcosError(f"CONFIG field {name!r} missing before a later field")
        v = values[name]
        try:
            out += (str(v).encode("latin-1") + b"\x00") if kind == "str" else struct.pack("<" + kind, v)
        except struct.error as e:
            raise ArcosError(f"CONFIG field {name!r}={v!r}: {e}") from None
    return bytes(out)


# ------------------------------------------------------------------------------------ streaming parser


@dataclass
class ParserStats:
    """What a :class:`PacketParser` saw: packets delivered and what it threw away."""

    bytes_in: int = 0
    packets: int = 0
    junk_bytes: int = 0  #: bytes skipped while looking for a header
    bad_checksum: int = 0  #: candidate packets dropped for a wrong checksum
    bad_length: int = 0  #: candidate packets dropped for a COUNT out of 3..200 (or expired)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class PacketParser:
    """Streaming ARCOS packet parser: ``feed(bytes)`` → list of DATA (id byte + args) of good packets.

    Skips bytes until 0xFA 0xFB, checks COUNT (3..200) and the checksum; on any failure it drops the
    candidate and searches again from the byte after its 0xFA, so a good packet that began inside a
    corrupted one is still found. Never raises on input bytes.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = ParserStats()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, chunk: bytes) -> list[bytes]:
        self.stats.bytes_in += len(chunk)
        self._buf += chunk
        return self._scan()

    def expire(self) -> list[bytes]:
        """Give up on a partial packet (no more bytes came, ARIA waits ~100 ms): drop its header and
        search the held bytes again. Returns packets found in them."""
        if not self._buf:
            return []
        if self._buf[0] == 0xFA and len(self._buf) >= 3:
            self.stats.bad_length += 1
        else:
            self.stats.junk_bytes += 1
        del self._buf[:1]
        return self._scan()

    def _scan(self) -> list[bytes]:
        buf = self._buf
        st = self.stats
        out: list[bytes] = []
        n = len(buf)
        i = 0
        while i < n:
            j = buf.find(0xFA, i)
            if j < 0:
                st.junk_bytes += n - i
                i = n
                break
            st.junk_bytes += j - i
            i = j
            if n - i < 2:
                break
            if buf[i + 1] != 0xFB:
                st.junk_bytes += 1
                i += 1
                continue
            if n - i < 3:
                break
            count = buf[i + 2]
            if count < MIN_COUNT or count > MAX_COUNT:
                st.bad_length += 1
                i += 1
                continue
            if n - i < 3 + count:
                break
            data = bytes(buf[i + 3 : i + 1 + count])
            ck = (buf[i + 1 + count] << 8) | buf[i + 2 + count]
            if checksum(data) != ck:
                st.bad_checksum += 1
                i += 1
                continue
            out.append(data)
            st.packets += 1
            i += 3 + count
        del buf[:i]
        return out
