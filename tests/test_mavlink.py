"""MavlinkBase against a small MAVLink 2 rover written here, with its own codec.

The rover below does not use ``robot_driver.mavlink`` nor pymavlink: it packs and parses MAVLink 2
frames by hand (header, payload with trailing zeros trimmed, X.25 / CRC-16-MCRF4XX with each
message's CRC_EXTRA, optional 13-byte signature checked with hashlib), so a bug in the driver's
codec cannot hide itself. It runs in a thread behind a real UDP socket on 127.0.0.1, a real TCP
socket, or the master side of a pseudo-terminal that the driver opens through pyserial.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import pty
import random
import select
import socket
import struct
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass, field

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot_driver.base import BaseDisconnected, BaseError
from robot_driver.clock import Clock
from robot_driver.mavlink import (
    EKF_ATTITUDE,
    EKF_CONST_POS_MODE,
    EKF_POS_HORIZ_ABS,
    EKF_POS_HORIZ_REL,
    EKF_PRED_POS_HORIZ_ABS,
    EKF_PRED_POS_HORIZ_REL,
    EKF_UNINITIALIZED,
    EKF_VELOCITY_HORIZ,
    ArmView,
    ConnectProgress,
    MavlinkBase,
    NedOrigin,
    arm_reason,
    arming_action,
    ekf_has_position,
    ekf_summary,
    gps_summary,
    load_signing_key,
    ned_to_odometry,
    parse_signing_key,
    recent_reasons,
    setpoint_fields,
)

# ---------------------------------------------------------------------------------------------------
# An independent MAVLink 2 codec (values from MAVLink common.xml / minimal.xml)

STX2 = 0xFD
#: msgid → (name, CRC_EXTRA, struct format of the base payload in wire order)
MSGS = {
    0: ("HEARTBEAT", 50, "<IBBBBB"),  # custom_mode type autopilot base_mode system_status mavlink_version
    1: ("SYS_STATUS", 124, "<IIIHHhHHHHHHb"),
    30: ("ATTITUDE", 39, "<I6f"),  # time_boot_ms roll pitch yaw rollspeed pitchspeed yawspeed
    32: ("LOCAL_POSITION_NED", 185, "<I6f"),  # time_boot_ms x y z vx vy vz
    66: ("REQUEST_DATA_STREAM", 148, "<HBBBB"),  # rate target_system target_component stream_id start
    76: ("COMMAND_LONG", 152, "<7fHBBB"),  # param1..7 command target_system target_component confirmation
    77: ("COMMAND_ACK", 143, "<HBBiBB"),  # command result progress result_param2 target_sys target_comp
    84: ("SET_POSITION_TARGET_LOCAL_NED", 143, "<I11fHBBB"),
    147: ("BATTERY_STATUS", 154, "<iih10HhBBBb"),
    253: ("STATUSTEXT", 83, "<B50s"),
}
SIGNING_EPOCH = 1420070400  # 2015-01-01 in Unix seconds


def x25(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum)."""
    crc = 0xFFFF
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def encode(
    msgid: int,
    values: tuple,
    seq: int = 0,
    sysid: int = 1,
    compid: int = 1,
    key: bytes | None = None,
    link_id: int = 0,
    timestamp: int = 0,
    crc_extra: int | None = None,
) -> bytes:
    """One MAVLink 2 frame; ``crc_extra`` overrides the message's own (to forge a mismatched frame)."""
    name, extra, fmt = MSGS[msgid]
    payload = struct.pack(fmt, *values).rstrip(b"\x00") or b"\x00"
    incompat = 0x01 if key is not None else 0
    header = struct.pack(
        "<BBBBBBBHB", STX2, len(payload), incompat, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF, msgid >> 16
    )
    crc = x25(header[1:] + payload + bytes([extra if crc_extra is None else crc_extra]))
    frame = header + payload + struct.pack("<H", crc)
    if key is not None:
        frame += bytes([link_id]) + timestamp.to_bytes(6, "little")
        frame += hashlib.sha256(key + frame).digest()[:6]
    return frame


@dataclass
class Frame:
    msgid: int
    sysid: int
    compid: int
    seq: int
    values: tuple
    raw: bytes
    signed: bool = False
    link_id: int = 0
    timestamp: int = 0

    @property
    def name(self) -> str:
        return MSGS[self.msgid][0]


class Parser:
    """Streaming MAVLink 2 parser: skips junk, drops frames with a bad CRC, counts both."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.bad_crc = 0
        self.junk = 0
        self.mavlink1 = 0

    def feed(self, data: bytes) -> list[Frame]:
        self.buf += data
        out: list[Frame] = []
        while True:
            i = self.buf.find(bytes([STX2]))
            if i < 0:
                self.junk += len(self.buf)
                self.buf.clear()
                return out
            if i:
                if 0xFE in self.buf[:i]:
                    self.mavlink1 += 1
                self.junk += i
                del self.buf[:i]
            if len(self.buf) < 10:
                return out
            plen, incompat = self.buf[1], self.buf[2]
            total = 10 + plen + 2 + (13 if incompat & 1 else 0)
            if len(self.buf) < total:
                return out
            raw = bytes(self.buf[:total])
            seq, sysid, compid, lo, hi = struct.unpack_from("<BBBHB", raw, 4)
            msgid = lo | hi << 16
            if msgid not in MSGS:
                del self.buf[:total]
                continue
            name, extra, fmt = MSGS[msgid]
            crc = struct.unpack_from("<H", raw, 10 + plen)[0]
            if x25(raw[1 : 10 + plen] + bytes([extra])) != crc:
                self.bad_crc += 1
                del self.buf[:1]
                continue
            del self.buf[:total]
            payload = raw[10 : 10 + plen].ljust(struct.calcsize(fmt), b"\x00")[: struct.calcsize(fmt)]
            f = Frame(msgid, sysid, compid, seq, struct.unpack(fmt, payload), raw)
            if incompat & 1:
                f.signed = True
                f.link_id = raw[-13]
                f.timestamp = int.from_bytes(raw[-12:-6], "little")
            out.append(f)


def signature_ok(raw: bytes, key: bytes) -> bool:
    """MAVLink 2 signature check: first 48 bits of SHA-256(key + frame up to the timestamp)."""
    return hashlib.sha256(key + raw[:-6]).digest()[:6] == raw[-6:]


def test_x25_reference_vector() -> None:
    assert x25(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def test_codec_round_trip_and_trimming() -> None:
    raw = encode(0, (15, 10, 3, 0x81, 4, 3), seq=7)
    assert raw[1] == 9  # nothing to trim: last byte (mavlink_version 3) non-zero
    raw0 = encode(30, (5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert raw0[1] == 1  # trailing zero bytes trimmed
    p = Parser()
    frames = p.feed(b"\x00junk" + raw + raw0)
    assert [f.name for f in frames] == ["HEARTBEAT", "ATTITUDE"] and frames[0].values[0] == 15
    assert p.junk == 5


# ---------------------------------------------------------------------------------------------------
# Transports for the rover


class UdpEnd:
    """The rover's UDP socket: listens on ``port`` and answers whoever spoke last, or sends to ``peer``."""

    def __init__(self, peer: tuple[str, int] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.peer = peer

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.sock], [], [], timeout)
        if not r:
            return b""
        try:
            data, addr = self.sock.recvfrom(65535)
        except ConnectionRefusedError:
            return b""
        self.peer = addr
        return data

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(data, self.peer)
            except ConnectionRefusedError:
                pass

    def close(self) -> None:
        self.sock.close()


class PtyEnd:
    """The master side of a pseudo-terminal; the driver opens ``self.path`` like /dev/ttyUSB0."""

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.master], [], [], timeout)
        if not r:
            return b""
        try:
            return os.read(self.master, 4096)
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except OSError:
            pass

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


class TcpEnd:
    """A TCP server on 127.0.0.1 accepting one client."""

    def __init__(self) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.conn: socket.socket | None = None

    def read(self, timeout: float) -> bytes:
        if self.conn is None:
            r, _, _ = select.select([self.srv], [], [], timeout)
            if r:
                self.conn, _ = self.srv.accept()
            return b""
        r, _, _ = select.select([self.conn], [], [], timeout)
        if not r:
            return b""
        try:
            return self.conn.recv(4096)
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        if self.conn is not None:
            try:
                self.conn.sendall(data)
            except OSError:
                pass

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.srv.close()


# ---------------------------------------------------------------------------------------------------
# The rover

GUIDED, HOLD, MANUAL = 15, 4, 0


@dataclass
class Rx:
    t: float
    frame: Frame


@dataclass
class Rover:
    """A skid-steer ArduPilot-like rover in NED: GUIDED velocity + yaw-rate setpoints, 3 s guided timeout."""

    end: object
    vehicle_type: int = 10  # GROUND_ROVER
    hb_period: float = 0.1
    mode: int = MANUAL
    armed: bool = False
    refuse_arm: int = 0
    denied: frozenset = frozenset()
    key: bytes | None = None  # verify incoming signatures and sign outgoing
    sign_outgoing: bool = True
    north: float = 0.0
    east: float = 0.0
    yaw: float = 0.0  # rad, clockwise from north
    voltage_mv: int = 12150
    cell_mv: tuple = (12100,)
    sensors_health: int = 0x2F  # SYS_STATUS health bits (present = enabled = 0x2F)
    camera_heartbeat: bool = True  # a second component (a camera) heartbeating with HOLD-like fields
    rx: list = field(default_factory=list)
    streams: dict = field(default_factory=dict)  # msgid → period s
    silent: bool = False
    pause_telemetry: bool = False
    after_refusal: str = ""  # a text sent after each arming refusal (a vehicle's boot chatter)
    reset_to_manual_at: float | None = None  # s after start: the end of a boot that resets the mode
    guided_arm_after: float = 0.0  # s after start before ARM in GUIDED is accepted (MANUAL: any time)
    arms: list = field(default_factory=list)  # (s after start, mode) of every arming

    def __post_init__(self) -> None:
        self.parser = Parser()
        self.lock = threading.Lock()
        self.seq = 0
        self.t0 = time.monotonic()
        self.v = 0.0
        self.yaw_rate = 0.0  # rad/s, clockwise positive
        self.last_setpoint = -math.inf
        self.next_due: dict = {}
        self.override: tuple | None = None
        self.sig_ts = int((time.time() - SIGNING_EPOCH) * 100_000)
        self.bad_signatures = 0
        self.unsigned_received = 0
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    # -------- sending
    def send(self, msgid: int, values: tuple, compid: int = 1, **kw) -> None:
        if self.key is not None and self.sign_outgoing:
            self.sig_ts += 1
            kw.setdefault("key", self.key)
            kw.setdefault("timestamp", self.sig_ts)
        self.end.write(encode(msgid, values, seq=self.seq, compid=compid, **kw))
        self.seq += 1

    def ack(self, command: int, result: int) -> None:
        self.send(77, (command, result, 0, 0, 255, 190))

    def text(self, s: str, severity: int = 3) -> None:
        self.send(253, (severity, s.encode()))

    def heartbeat(self) -> None:
        base_mode = 0x01 | (0x80 if self.armed else 0) | (0x08 if self.mode == GUIDED else 0)
        self.send(0, (self.mode, self.vehicle_type, 3, base_mode, 4, 3))
        if self.camera_heartbeat:  # another component: not the autopilot, must be ignored
            self.send(0, (HOLD, 30, 8, 0, 4, 3), compid=100)

    def telemetry(self, msgid: int) -> None:
        ms = int((time.monotonic() - self.t0) * 1000)
        if self.override is not None and msgid in (30, 32):
            n, e, yaw, vn, ve, yawspeed = self.override
        else:
            n, e, yaw = self.north, self.east, self.yaw
            vn, ve, yawspeed = self.v * math.cos(yaw), self.v * math.sin(yaw), self.yaw_rate
        if msgid == 32:
            self.send(32, (ms, n, e, 0.0, vn, ve, 0.0))
        elif msgid == 30:
            self.send(30, (ms, 0.0, 0.0, yaw, 0.0, 0.0, yawspeed))
        elif msgid == 1:
            self.send(1, (0x2F, 0x2F, self.sensors_health, 100, self.voltage_mv, 150, 0, 0, 0, 0, 0, 0, 80))
        elif msgid == 147:
            cells = list(self.cell_mv) + [0xFFFF] * (10 - len(self.cell_mv))
            self.send(147, (-1, -1, 2500, *cells, 150, 0, 1, 1, 77))

    # -------- receiving
    def handle(self, f: Frame) -> None:
        if self.key is not None:
            if not f.signed:
                self.unsigned_received += 1
                return  # drop, like ArduPilot on a signed link
            if not signature_ok(f.raw, self.key):
                self.bad_signatures += 1
                return
        now = time.monotonic()
        self.rx.append(Rx(now, f))
        v = f.values
        if f.name == "COMMAND_LONG":
            p, cmd = v[:7], v[7]
            if cmd == 511:
                msgid = int(p[0])
                if msgid in self.denied:
                    self.ack(511, 2)
                    self.text(f"No ap_message for mavlink id ({msgid})", 6)
                else:
                    self.streams[msgid] = p[1] / 1e6
                    self.ack(511, 0)
            elif cmd == 176:
                if self.armed and int(p[1]) == GUIDED:
                    self.ack(176, 4)
                else:
                    self.mode = int(p[1])
                    self.ack(176, 0)
            elif cmd == 400:
                if p[0] == 1.0:
                    early = self.mode == GUIDED and now - self.t0 < self.guided_arm_after
                    if self.refuse_arm > 0 or early:
                        self.refuse_arm = max(0, self.refuse_arm - 1)
                        self.text("PreArm: EKF3 waiting for GPS")
                        self.ack(400, 4)
                        if self.after_refusal:
                            self.text(self.after_refusal, 6)
                    else:
                        if not self.armed:
                            self.arms.append((now - self.t0, self.mode))
                        self.armed = True
                        self.ack(400, 0)
                else:
                    self.armed = False
                    self.v = self.yaw_rate = 0.0
                    self.ack(400, 0)
            else:
                self.ack(cmd, 3)  # UNSUPPORTED
        elif f.name == "REQUEST_DATA_STREAM":
            rate, _, _, stream, start = v
            group = {6: [32], 10: [30], 2: [1], 12: [147]}.get(stream, [])
            for m in group:
                if start and rate:
                    self.streams[m] = 1.0 / rate
        elif f.name == "SET_POSITION_TARGET_LOCAL_NED":
            if self.mode == GUIDED and self.armed:
                self.v, self.yaw_rate = v[4], v[11]
                self.last_setpoint = now

    def run(self) -> None:
        last = time.monotonic()
        while self.running:
            data = self.end.read(0.005)
            with self.lock:
                if data:
                    for f in self.parser.feed(data):
                        self.handle(f)
                now = time.monotonic()
                dt, last = now - last, now
                if self.reset_to_manual_at is not None and now - self.t0 >= self.reset_to_manual_at:
                    self.reset_to_manual_at = None
                    self.mode = MANUAL  # the boot ends in INITIAL_MODE, whatever was asked before
                    self.text("Flight mode change failed", 4)
                    self.heartbeat()  # ArduPilot sends one on every mode change (Rover::set_mode)
                    self.next_due["hb"] = now + self.hb_period
                if now - self.last_setpoint > 3.0 or self.mode != GUIDED or not self.armed:
                    self.v = self.yaw_rate = 0.0
                self.yaw = math.remainder(self.yaw + self.yaw_rate * dt, 2 * math.pi)
                self.north += self.v * math.cos(self.yaw) * dt
                self.east += self.v * math.sin(self.yaw) * dt
                if self.silent:
                    continue
                if now >= self.next_due.get("hb", 0.0):
                    self.next_due["hb"] = now + self.hb_period
                    self.heartbeat()
                if self.pause_telemetry:
                    continue
                for msgid, period in list(self.streams.items()):
                    if period > 0 and now >= self.next_due.get(msgid, 0.0):
                        self.next_due[msgid] = now + period
                        self.telemetry(msgid)

    def close(self) -> None:
        self.running = False
        self.thread.join(2.0)
        self.end.close()

    # -------- what the rover saw
    def received(self, name: str, since: float = 0.0) -> list[Rx]:
        with self.lock:
            return [r for r in self.rx if r.frame.name == name and r.t >= since]

    def commands(self, cmd: int, since: float = 0.0) -> list[tuple]:
        return [r.frame.values for r in self.received("COMMAND_LONG", since) if r.frame.values[7] == cmd]


def fast_base(url: str, **kw) -> MavlinkBase:
    kw.setdefault("arm_retry_period", 0.05)
    kw.setdefault("ack_timeout", 0.5)
    return MavlinkBase(url, **kw)


@pytest.fixture
def udp_rover():
    rovers = []

    def make(**kw) -> tuple[Rover, MavlinkBase]:
        r = Rover(UdpEnd(), **kw)
        rovers.append(r)
        return r, fast_base(f"udpout:127.0.0.1:{r.end.port}")

    yield make
    for r in rovers:
        r.close()


def drive(base: MavlinkBase, u1: float, u2: float, seconds: float) -> None:
    """What a driver loop does: a setpoint every keepalive period, polling in between."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        base.send_velocity(u1, u2)
        base.poll(timeout=base.keepalive_period)


# ---------------------------------------------------------------------------------------------------
# Connection sequence


def test_connect_sequence_over_udp(udp_rover) -> None:
    rover, base = udp_rover(refuse_arm=3, denied=frozenset({147}))
    t_start = time.monotonic()
    info = base.connect(timeout=8.0)
    try:
        assert (info.protocol, info.name, info.robot_class, info.subclass) == (
            "mavlink",
            "sys1",
            "GROUND_ROVER",
            "ARDUPILOTMEGA",
        )
        st_ = base.status
        assert st_.ready and st_.connected and st_.motors_enabled and st_.mode == "GUIDED"
        with rover.lock:
            frames = [r.frame for r in rover.rx]
        # every frame: MAVLink 2 from the ground station 255, nothing in MAVLink 1
        assert frames and all(f.raw[0] == STX2 and f.sysid == 255 for f in frames)
        assert rover.parser.mavlink1 == 0
        names = [f.name for f in frames]
        assert names[0] == "HEARTBEAT"
        hb = frames[0].values  # custom_mode type autopilot base_mode system_status version
        assert hb[1] == 6 and hb[2] == 8  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        cmds = [f.values for f in frames if f.name == "COMMAND_LONG"]
        assert all(c[8:10] == (1, 1) for c in cmds)  # target system 1, component 1
        intervals = [(int(c[0]), c[1]) for c in cmds if c[7] == 511]
        assert intervals == [(32, 100000.0), (30, 100000.0), (1, 100000.0), (147, 100000.0),
                             (193, 500000.0), (24, 500000.0)]  # then EKF_STATUS_REPORT, GPS_RAW_INT at 2 Hz
        # DENIED BATTERY_STATUS → the legacy stream request for its group (EXTRA3 = 12)
        rds = [f.values for f in frames if f.name == "REQUEST_DATA_STREAM"]
        assert [(v[3], v[4]) for v in rds] == [(12, 1)] and rds[0][0] == 10
        assert "DENIED" in base.telemetry_requests["BATTERY_STATUS"]
        assert "ACCEPTED" in base.telemetry_requests["ATTITUDE"]
        assert len(base.warnings) == 1 and base.warnings[0].startswith(
            "BATTERY_STATUS: SET_MESSAGE_INTERVAL: DENIED"
        )
        # GUIDED (custom mode 15, base_mode flag CUSTOM_MODE_ENABLED) before the first arm request
        order = [(f.values[7], f.values[0], f.values[1]) for f in frames if f.name == "COMMAND_LONG"]
        i_mode = next(i for i, o in enumerate(order) if o[0] == 176)
        i_arm = next(i for i, o in enumerate(order) if o[0] == 400)
        assert order[i_mode][1:] == (1.0, 15.0) and i_mode < i_arm
        arms = [o for o in order if o[0] == 400]
        assert len(arms) == 4 and all(a[1] == 1.0 for a in arms)  # refused 3 times, then accepted
        assert rover.armed and rover.mode == GUIDED
        assert "PreArm: EKF3 waiting for GPS" in base.recent_statustext
        assert time.monotonic() - t_start < 8.0
    finally:
        base.close()


def test_connect_over_udpin_and_tcp() -> None:
    # udpin: the driver listens, the rover speaks first
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    base = fast_base(f"udpin:127.0.0.1:{port}")
    rover = Rover(UdpEnd(peer=("127.0.0.1", port)))
    try:
        base.connect(timeout=5.0)
        assert base.status.ready
        base.close()
        assert not rover.armed
    finally:
        rover.close()
    rover = Rover(TcpEnd())
    try:
        base = fast_base(f"tcp:127.0.0.1:{rover.end.port}")
        base.connect(timeout=5.0)
        drive(base, 0.2, 0.0, 0.3)
        assert base.odometry is not None and base.status.ready
        base.close()
        assert not rover.armed
    finally:
        rover.close()


def test_refuses_a_vehicle_that_is_not_a_rover(udp_rover) -> None:
    rover, base = udp_rover(vehicle_type=2)  # QUADROTOR
    with pytest.raises(BaseError, match="QUADROTOR.*not a GROUND_ROVER"):
        base.connect(timeout=3.0)
    assert not rover.received("COMMAND_LONG")  # not a single command to it


def test_arming_never_accepted_gives_a_clear_error(udp_rover) -> None:
    rover, base = udp_rover(refuse_arm=10**6)
    t = time.monotonic()
    with pytest.raises(BaseError, match=r"not armed in GUIDED within 1.5 s of pre-arm wait: \d+ arming "
                       r"attempts, refused \d+ times \(last answer FAILED\).*vehicle says: EKF3 waiting"):
        base.connect(timeout=3.0, arm_timeout=1.5)
    assert time.monotonic() - t < 4.5
    assert not rover.armed


# ---------------------------------------------------------------------------------------------------
# Setpoints, rates, heartbeats


def test_setpoints_heartbeats_over_a_pseudo_terminal() -> None:
    end = PtyEnd()
    rover = Rover(end)
    base = fast_base(end.path, baud=57600)
    try:
        base.connect(timeout=5.0)
        assert base.keepalive_period <= 0.2

        def moving() -> list:  # the setpoints of the drive below (connect() ends with a zero one)
            got = rover.received("SET_POSITION_TARGET_LOCAL_NED")
            return [r.frame for r in got if r.frame.values[4] != 0]  # values[4]: vx

        # what a driver loop does (drive()), counting its calls and the longest time between two of them
        calls, calls_at = 0, [time.monotonic()]
        while calls_at[-1] - calls_at[0] < 1.6:
            base.send_velocity(0.4, 0.3)
            calls += 1
            base.poll(timeout=base.keepalive_period)
            calls_at.append(time.monotonic())
        longest_call_gap = max(b - a for a, b in zip(calls_at, calls_at[1:], strict=False))
        # one setpoint on the wire for every call (at least one per keepalive period of the loop)
        deadline = time.monotonic() + 10.0
        while len(moving()) < calls:
            assert time.monotonic() < deadline, "setpoints missing on the wire"
            time.sleep(0.02)
        sps = moving()
        assert len(sps) == calls
        for f in sps:
            (ms, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate, mask, ts, tc, frame) = f.values
            assert (frame, mask, ts, tc) == (8, 1511, 1, 1)
            assert vx == pytest.approx(0.4, abs=1e-6) and yaw_rate == pytest.approx(-0.3, abs=1e-6)
            assert vy == 0.0 and vz == 0.0
        # the rover turned clockwise-negative, i.e. counter-clockwise seen from above
        assert rover.yaw < -0.3
        hbs = [r.t for r in rover.received("HEARTBEAT")]  # 1 Hz since connect() began
        # no more often than 1 Hz; at least every second of the owner's loop (a loop that a busy machine
        # held up for longer sends the next one at its next call)
        gaps = [b - a for a, b in zip(hbs, hbs[1:], strict=False)]
        assert len(hbs) >= 2 and max(gaps) < 1.3 + longest_call_gap
        assert min(gaps) > 0.5
        # the owner stops polling: heartbeats stop too (no thread keeps the vehicle's GCS failsafe quiet)
        t2 = time.monotonic()
        time.sleep(1.7)
        assert rover.received("HEARTBEAT", since=t2 + 0.05) == []
        base.poll(0.05)
        assert rover.received("HEARTBEAT", since=t2 + 0.05)
    finally:
        base.close()
        rover.close()
    assert not rover.armed


def test_stop_sends_zero_and_stays_armed(udp_rover) -> None:
    rover, base = udp_rover()
    base.connect(timeout=5.0)
    try:
        drive(base, 0.5, -0.2, 0.3)
        t = time.monotonic()
        base.stop()
        base.poll(0.2)
        sp = rover.received("SET_POSITION_TARGET_LOCAL_NED", since=t)[0].frame.values
        assert sp[4] == 0.0 and sp[11] == 0.0
        assert rover.armed and base.status.ready
        with pytest.raises(BaseError, match="finite"):
            base.send_velocity(float("nan"), 0.0)
    finally:
        base.close()


# ---------------------------------------------------------------------------------------------------
# Odometry and status


def test_odometry_and_status_conversion(udp_rover) -> None:
    rover, base = udp_rover(north=10.0, east=-5.0, yaw=math.pi / 6, voltage_mv=12150, cell_mv=(12100,))
    base.connect(timeout=5.0)
    try:
        base.poll(0.4)
        o = base.odometry
        assert o is not None and abs(o.x) < 1e-6 and abs(o.y) < 1e-6 and abs(o.theta) < 1e-6
        y0 = math.pi / 6
        # 2 m along the start heading, turned 0.5 rad counter-clockwise (yaw decreases), 0.3 m/s forward,
        # yaw speed -0.2 rad/s (counter-clockwise)
        yaw = y0 - 0.5
        with rover.lock:
            rover.override = (
                10 + 2 * math.cos(y0),
                -5 + 2 * math.sin(y0),
                yaw,
                0.3 * math.cos(yaw),
                0.3 * math.sin(yaw),
                -0.2,
            )
        base.poll(0.4)
        o = base.odometry
        assert (o.x, o.y, o.theta, o.v, o.w) == pytest.approx((2.0, 0.0, 0.5, 0.3, 0.2), abs=1e-5)
        # 1 m to the left of the start heading (left of a yaw in NED is yaw − 90°)
        with rover.lock:
            rover.override = (
                10 + math.cos(y0 - math.pi / 2),
                -5 + math.sin(y0 - math.pi / 2),
                y0 + 3.0,
                0.0,
                0.0,
                0.0,
            )
        base.poll(0.4)
        o = base.odometry
        assert (o.x, o.y) == pytest.approx((0.0, 1.0), abs=1e-5)
        assert o.theta == pytest.approx(-3.0, abs=1e-5)
        assert abs(o.stamp_ns - time.time_ns()) < 5e9
        s = base.status
        assert s.battery_v == pytest.approx(12.1)  # BATTERY_STATUS (primary battery) preferred
        assert base.battery_remaining == 77
        assert s.faults == ()
    finally:
        base.close()


def test_battery_from_sys_status_when_battery_status_is_denied(udp_rover) -> None:
    rover, base = udp_rover(denied=frozenset({147}), cell_mv=(), sensors_health=0x2F & ~0x20)
    base.connect(timeout=5.0)
    try:
        base.poll(0.4)
        s = base.status
        assert s.battery_v == pytest.approx(12.15)  # no cell voltage in BATTERY_STATUS: SYS_STATUS
        assert base.battery_remaining == 77  # BATTERY_STATUS (streamed by the legacy group) preferred
        assert s.faults == ("unhealthy sensors: gps",) and s.ready  # reported, not a reason to stop
    finally:
        base.close()


@given(
    x0=st.floats(-100, 100),
    y0=st.floats(-100, 100),
    yaw0=st.floats(-math.pi, math.pi),
    x=st.floats(-50, 50),
    y=st.floats(-50, 50),
    th=st.floats(-3.1, 3.1),
    v=st.floats(-2, 2),
    w=st.floats(-2, 2),
)
def test_ned_to_odometry_inverts_the_rep103_frame(x0, y0, yaw0, x, y, th, v, w) -> None:
    # build NED from a known pose in the start frame (x forward at start, y left, θ CCW):
    # forward at start = (cos yaw0, sin yaw0) in (north, east); left = (sin yaw0, −cos yaw0)
    n = x0 + x * math.cos(yaw0) + y * math.sin(yaw0)
    e = y0 + x * math.sin(yaw0) - y * math.cos(yaw0)
    yaw = yaw0 - th
    out = ned_to_odometry(NedOrigin(x0, y0, yaw0), n, e, yaw, v * math.cos(yaw), v * math.sin(yaw), -w)
    assert out[:2] == pytest.approx((x, y), abs=1e-6)
    assert math.remainder(out[2] - th, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi < out[2] <= math.pi
    assert out[3:] == pytest.approx((v, w), abs=1e-9)


@given(u1=st.floats(-5, 5), u2=st.floats(-5, 5))
def test_setpoint_fields(u1, u2) -> None:
    f = setpoint_fields(u1, u2)
    assert (f["coordinate_frame"], f["type_mask"], f["vx"], f["vy"], f["yaw_rate"]) == (8, 1511, u1, 0.0, -u2)
    # 1511 ignores position (1|2|4), vz (32), accelerations (64|128|256) and yaw (1024)
    assert f["type_mask"] == 1 | 2 | 4 | 32 | 64 | 128 | 256 | 1024


# ---------------------------------------------------------------------------------------------------
# Faults


def test_hold_fallback_is_reported_not_fought(udp_rover) -> None:
    rover, base = udp_rover()
    base.connect(timeout=5.0)
    try:
        drive(base, 0.5, 0.0, 0.3)
        with rover.lock:
            rover.mode = HOLD  # GCS failsafe → HOLD
            t_hold = time.monotonic()
        drive(base, 0.5, 0.0, 0.6)
        s = base.status
        assert not s.ready and s.mode == "HOLD" and s.connected
        assert any("left GUIDED" in f and "HOLD" in f for f in s.faults)
        assert rover.commands(176, since=t_hold) == []  # never tried to take the vehicle back
        # not a single setpoint once the driver has heard the heartbeat in HOLD (heartbeats every 0.1 s)
        assert rover.received("SET_POSITION_TARGET_LOCAL_NED", since=t_hold + 0.25) == []
        assert rover.received("HEARTBEAT", since=t_hold + 0.25)  # still talking to it
        # the pilot puts it back into GUIDED: still latched, still zero
        with rover.lock:
            rover.mode = GUIDED
            t_back = time.monotonic()
        drive(base, 0.5, 0.0, 0.4)
        assert not base.status.ready
        later = rover.received("SET_POSITION_TARGET_LOCAL_NED", since=t_back)
        assert later and all(r.frame.values[4] == 0.0 for r in later)
        # an explicit resume re-engages
        with rover.lock:
            rover.mode = HOLD
        base.resume(timeout=3.0)
        assert base.status.ready and rover.mode == GUIDED and rover.armed
    finally:
        base.close()


def test_disarm_on_close_and_estop(udp_rover) -> None:
    rover, base = udp_rover()
    base.connect(timeout=5.0)
    drive(base, 0.5, 0.0, 0.2)
    t = time.monotonic()
    base.close()
    assert not rover.armed
    disarms = rover.commands(400, since=t)
    assert disarms and disarms[0][0] == 0.0 and disarms[0][1] == 0.0
    sps = rover.received("SET_POSITION_TARGET_LOCAL_NED", since=t)
    assert sps and sps[0].frame.values[4] == 0.0  # zero setpoint before the disarm
    base.close()  # twice is fine
    base.connect(timeout=5.0)
    try:
        t = time.monotonic()
        base.estop()
        assert not rover.armed
        assert rover.commands(400, since=t)[0][:2] == (0.0, 21196.0)  # forced disarm
        s = base.status
        assert not s.ready and "e-stop: disarmed" in s.faults
    finally:
        base.close()


def test_junk_and_corrupted_frames_are_skipped(udp_rover) -> None:
    rover, base = udp_rover()
    base.connect(timeout=5.0)
    try:
        base.poll(0.3)
        with rover.lock:
            rover.pause_telemetry = True
        base.poll(0.2)
        good = base.odometry
        errors0 = base.rx_errors
        rng = random.Random(4)
        with rover.lock:
            # junk (boot text and random bytes), a bit-flipped ATTITUDE, a LOCAL_POSITION_NED whose CRC
            # used the wrong CRC_EXTRA, a truncated frame
            rover.end.write(
                b"Init Gyro***\r\n" + bytes(rng.randrange(256) for _ in range(300)).replace(b"\xfd", b"")
            )
            bad = bytearray(encode(30, (1, 0.0, 0.0, 2.5, 0.0, 0.0, 1.0), seq=200))
            bad[14] ^= 0x10
            rover.end.write(bytes(bad))
            rover.end.write(encode(32, (1, 999.0, 999.0, 0.0, 0.0, 0.0, 0.0), seq=201, crc_extra=0))
        base.poll(0.3)
        assert base.odometry == good  # nothing from the corrupted frames
        assert base.rx_errors >= errors0 + 3
        assert base.status.ready
        with rover.lock:
            rover.pause_telemetry = False
        assert base.poll(0.4)  # good frames afterwards are read again
        assert abs(base.odometry.x) < 50
    finally:
        base.close()


def test_silent_vehicle_is_reported_and_raises(udp_rover) -> None:
    rover, base = udp_rover()
    base.link_timeout = 0.5
    base.connect(timeout=5.0)
    with rover.lock:
        rover.silent = True
    t = time.monotonic()
    with pytest.raises(BaseDisconnected, match="no heartbeat"):
        while time.monotonic() - t < 3.0:
            base.send_velocity(0.3, 0.0)
            base.poll(0.1)
    assert time.monotonic() - t < 1.5
    s = base.status
    assert not s.connected and not s.ready and any("no heartbeat" in f for f in s.faults)
    base.close()


def test_an_armed_vehicle_in_another_mode_is_not_taken_over(udp_rover) -> None:
    rover, base = udp_rover(armed=True, mode=HOLD)
    with pytest.raises(BaseError, match="armed in HOLD"):
        base.connect(timeout=3.0)
    assert rover.commands(176) == [] and rover.commands(400) == [] and rover.armed


def test_port_or_socket_closed_mid_run_raises_disconnected() -> None:
    end = PtyEnd()
    rover = Rover(end)
    base = fast_base(end.path)
    base.connect(timeout=5.0)
    drive(base, 0.2, 0.0, 0.2)
    rover.running = False
    rover.thread.join(2.0)
    os.close(end.master)  # the USB adapter is unplugged
    t = time.monotonic()
    with pytest.raises(BaseDisconnected, match=end.path):
        while time.monotonic() - t < 3.0:
            base.send_velocity(0.2, 0.0)
            base.poll(0.05)
    assert time.monotonic() - t < 1.0
    base.close()  # after a lost link: no exception
    assert not base.status.connected
    os.close(end.slave)
    rover = Rover(TcpEnd())
    try:
        base = fast_base(f"tcp:127.0.0.1:{rover.end.port}")
        base.connect(timeout=5.0)
        rover.running = False
        rover.thread.join(2.0)
        rover.end.conn.close()  # the simulator is restarted (closed or reset, both are a lost link)
        with pytest.raises(BaseDisconnected, match=r"TCP link .*(closed by the vehicle|reset)"):
            base.poll(0.5)
        base.close()
    finally:
        rover.close()


@pytest.mark.parametrize("what", ["silent", "arcos", "mavlink_other_system"])
def test_wrong_device_gives_a_clear_error(what) -> None:
    end = PtyEnd()
    stop = threading.Event()

    def talk() -> None:
        while not stop.is_set():
            if what == "arcos":  # a Pioneer SIP-like stream: 0xFA 0xFB header, not MAVLink
                end.write(bytes([0xFA, 0xFB, 0x06, 0x32, 0x00, 0x00, 0x00, 0x32, 0x00]) * 4)
            elif what == "mavlink_other_system":
                end.write(encode(0, (0, 10, 3, 1, 4, 3), sysid=7))
            end.read(0.05)

    th = threading.Thread(target=talk, daemon=True)
    th.start()
    base = fast_base(end.path)
    try:
        with pytest.raises(BaseError) as e:
            base.connect(timeout=1.0)
        msg = str(e.value)
        assert end.path in msg and "no MAVLink vehicle heartbeat" in msg
        expect = {
            "silent": "received nothing",
            "arcos": "not valid MAVLink frames (wrong baud rate, or another protocol?)",
            "mavlink_other_system": "only from other systems/components (7/1), none from 1/1",
        }[what]
        assert expect in msg
    finally:
        stop.set()
        th.join(1.0)
        end.close()


# ---------------------------------------------------------------------------------------------------
# Signing

KEY = bytes(range(0x40, 0x60))  # 32 bytes


def test_signed_link(tmp_path, caplog, capsys) -> None:
    caplog.set_level(logging.DEBUG)
    keyfile = tmp_path / "rover.key"
    keyfile.write_text(KEY.hex() + "\n")
    key = load_signing_key(keyfile)
    assert key == KEY
    rover = Rover(UdpEnd(), key=KEY, refuse_arm=1)
    base = fast_base(f"udpout:127.0.0.1:{rover.end.port}", signing_key=key)
    try:
        base.connect(timeout=5.0)
        drive(base, 0.3, 0.1, 0.5)
        base.close()
        with rover.lock:
            frames = [r.frame for r in rover.rx]
        assert rover.unsigned_received == 0 and rover.bad_signatures == 0
        assert len(frames) > 10 and all(f.signed and signature_ok(f.raw, KEY) for f in frames)
        ts = [f.timestamp for f in frames]
        assert all(b > a for a, b in zip(ts, ts[1:], strict=False))  # strictly increasing
        now_ts = (time.time() - SIGNING_EPOCH) * 100_000
        assert abs(ts[-1] - now_ts) < 60 * 100_000  # 10 µs units since 2015, within a minute of now
        assert len({f.link_id for f in frames}) == 1
        assert not rover.armed
    finally:
        rover.close()
    out = capsys.readouterr()
    text = out.out + out.err + caplog.text + repr(base) + str(base.status)
    assert (
        KEY.hex() not in text.lower() and KEY.hex().upper() not in text and KEY.decode("latin-1") not in text
    )


def test_unsigned_or_wrongly_signed_vehicle_is_rejected(caplog) -> None:
    caplog.set_level(logging.DEBUG)
    for kw in ({"key": KEY, "sign_outgoing": False}, {"key": bytes(32)}):
        rover = Rover(UdpEnd(), **kw)
        # the rover checks our frames with its key; with a zero key it sees only bad signatures
        base = fast_base(f"udpout:127.0.0.1:{rover.end.port}", signing_key=KEY)
        try:
            with pytest.raises(BaseError) as e:
                base.connect(timeout=1.0)
            assert "not valid MAVLink" in str(e.value) and "signed" in str(e.value)
            assert base.rx_errors > 0
            assert not rover.armed
            assert KEY.hex() not in str(e.value)
        finally:
            rover.close()
    assert KEY.hex() not in caplog.text


@given(key=st.binary(min_size=32, max_size=32), pad=st.sampled_from(["", "\n", "  \r\n"]))
def test_signing_key_raw_and_hex(key, pad) -> None:
    assert parse_signing_key(key, "k") == key
    assert parse_signing_key((key.hex() + pad).encode(), "k") == key
    assert parse_signing_key((key.hex().upper() + pad).encode(), "k") == key


@given(data=st.binary(max_size=100).filter(lambda b: len(b) != 32 and len(b.strip()) != 64))
def test_signing_key_bad_lengths_name_the_length_not_the_content(data) -> None:
    with pytest.raises(BaseError) as e:
        parse_signing_key(data, "file x.key")
    msg = str(e.value)
    assert "file x.key" in msg and f"got {len(data)} bytes" in msg
    assert len(data) < 4 or data.hex() not in msg


def test_signing_key_sources_and_errors(tmp_path, monkeypatch) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_signing_key(raw) == KEY
    monkeypatch.setenv("ROVER_KEY", KEY.hex())
    assert load_signing_key(None, "ROVER_KEY") == KEY
    monkeypatch.setenv("ROVER_KEY", "")
    assert load_signing_key(None, "ROVER_KEY") is None
    assert load_signing_key(None, None) is None
    short = tmp_path / "short.key"
    short.write_text(KEY.hex()[:40])
    with pytest.raises(BaseError) as e:
        load_signing_key(short)
    assert str(short) in str(e.value) and "40 bytes" in str(e.value) and KEY.hex()[:40] not in str(e.value)
    nothex = tmp_path / "nothex.key"
    nothex.write_text("z" * 64)
    with pytest.raises(BaseError, match="not hexadecimal"):
        load_signing_key(nothex)
    with pytest.raises(BaseError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


def test_a_signing_key_file_is_read_no_further_than_a_key_could_be(tmp_path) -> None:
    """A key file pointing at an endless or huge file (``/dev/zero``, a log) is refused after 4 KiB, not
    read whole; a key with white space around it is still a key."""
    padded = tmp_path / "padded.key"
    padded.write_text("\n" * 100 + KEY.hex() + " \n" * 100)
    assert load_signing_key(padded) == KEY
    big = tmp_path / "big.key"
    with open(big, "wb") as f:
        f.truncate(1 << 30)  # 1 GiB, sparse
    with pytest.raises(BaseError, match="more than 4096 bytes") as e:
        load_signing_key(big)
    assert str(big) in str(e.value)
    fifo = tmp_path / "endless"
    os.mkfifo(fifo)
    writer = subprocess.Popen([sys.executable, "-c", f"import os; f = open({str(fifo)!r}, 'wb'); "
                               "[f.write(bytes(65536)) for _ in range(1000)]"], stderr=subprocess.DEVNULL)
    try:
        with pytest.raises(BaseError, match="more than 4096 bytes"):
            load_signing_key(fifo)
    finally:
        writer.kill()
        writer.wait()


# ---------------------------------------------------------------------------------------------------
# Configuration


def test_ardurover_config(tmp_path, monkeypatch) -> None:
    from omniservo.paths import resolve_config

    path = resolve_config("ardurover", "bases")
    monkeypatch.delenv("OMNISERVO_MAVLINK_KEY", raising=False)
    base = MavlinkBase.from_config(path)
    assert base.url.startswith("udpin:") and base.keepalive_period <= 0.2 and not base.signing
    lim = base.limits
    assert (
        lim is not None and 0 < lim.max_v <= 5 and 0 < lim.max_w and 0 < lim.max_acc_v and 0 < lim.max_acc_w
    )
    assert (base.arm_timeout, base.mode_retry_period) == (90.0, 1.0)  # from power-on a Rover needs ~40 s
    base = MavlinkBase.from_config(path, port="/dev/ttyUSB0", baud=57600)
    assert (base.url, base.baud) == ("/dev/ttyUSB0", 57600)
    (tmp_path / "k.key").write_bytes(KEY)
    cfg = tmp_path / "mine.yaml"
    cfg.write_text("protocol: mavlink\nurl: tcp:127.0.0.1:5760\nsigning: {key_file: k.key}\n")
    b = MavlinkBase.from_config(cfg)
    assert b.signing and KEY.hex() not in repr(b)
    cfg.write_text("protocol: arcos\n")
    with pytest.raises(BaseError, match="expected 'mavlink'"):
        MavlinkBase.from_config(cfg)
    for field_, value in (("arm_timeout", "0"), ("mode_retry_period", ".inf"), ("arm_timeout", "soon")):
        cfg.write_text(f"protocol: mavlink\nurl: udpin:0.0.0.0:1\n{field_}: {value}\n")
        with pytest.raises(BaseError, match=f"{cfg}: field '{field_}' must be a finite number > 0"):
            MavlinkBase.from_config(cfg)
    cfg.write_text("protocol: mavlink\nurl: udpin:0.0.0.0:1\narm_timeout: 12.5\n")
    assert MavlinkBase.from_config(cfg).arm_timeout == 12.5
    cfg.write_text("protocol: mavlink\nurl: udpin:0.0.0.0:1\nlimits: {max_v: 1}\n")
    with pytest.raises(BaseError, match=str(cfg) + ".*max_w"):
        MavlinkBase.from_config(cfg)


# ---------------------------------------------------------------------------------------------------
# A vehicle from power-on: the pre-arm wait, the mode it resets to, the reasons it gives

MODES = st.one_of(st.none(), st.sampled_from([0, 1, 3, 4, 5, 10, 11, 15, 16]))
TIMES = st.one_of(st.just(-math.inf), st.floats(0.0, 100.0))


@st.composite
def arm_views(draw) -> ArmView:
    return ArmView(
        now=draw(st.floats(0.0, 100.0)),
        mode=draw(MODES),
        armed=draw(st.booleans()),
        last_mode_request=draw(TIMES),
        last_arm_request=draw(TIMES),
        arm_answer=draw(st.one_of(st.none(), st.sampled_from([0, 1, 2, 3, 4]))),
        arm_answer_time=draw(TIMES),
        last_disarm_request=draw(TIMES),
        we_sent_arm=draw(st.booleans()),
        armable=draw(st.booleans()),
        mode_retry_period=draw(st.floats(0.05, 5.0)),
        arm_retry_period=draw(st.floats(0.05, 5.0)),
        ack_timeout=draw(st.floats(0.05, 5.0)),
    )


@given(v=arm_views())
def test_arming_action_arms_only_a_disarmed_vehicle_in_guided_and_never_more_often_than_asked(v) -> None:
    a = arming_action(v)
    assert a in ("done", "set_mode", "arm", "disarm", "foreign", "wait")
    assert (a == "done") == (v.armed and v.mode == 15)
    if a == "arm":
        assert v.mode == 15 and not v.armed
        assert v.now - v.last_arm_request >= min(v.arm_retry_period, 0.25)
        if not v.armable:
            assert v.now - v.last_arm_request >= v.arm_retry_period
        if v.last_arm_request > -math.inf and v.arm_answer is None:
            assert v.now - v.last_arm_request >= v.ack_timeout  # not while the answer is on its way
    if a == "set_mode":
        assert v.mode != 15 and not v.armed and v.now - v.last_mode_request >= v.mode_retry_period
    if a == "disarm":  # ours, armed in the wrong mode
        assert v.armed and v.mode != 15 and v.we_sent_arm
    if a == "foreign":  # armed in another mode by someone else: never touched
        assert v.armed and v.mode != 15 and not v.we_sent_arm


def test_arming_action_in_the_order_of_a_boot() -> None:
    from dataclasses import replace

    v = ArmView(now=0.0, mode=16, armed=False, last_mode_request=-math.inf, last_arm_request=-math.inf,
                arm_answer=None, arm_answer_time=-math.inf, last_disarm_request=-math.inf, we_sent_arm=False,
                armable=False, mode_retry_period=1.0, arm_retry_period=2.0, ack_timeout=1.0)
    assert arming_action(v) == "set_mode"  # INITIALISING: ask for GUIDED
    assert arming_action(replace(v, now=0.5, last_mode_request=0.0)) == "wait"
    g = replace(v, now=0.6, mode=15, last_mode_request=0.0)
    assert arming_action(g) == "arm"
    # the boot ends in MANUAL 0.7 s later: GUIDED again, once a second, and no ARM meanwhile
    m = replace(g, now=1.3, mode=0, last_arm_request=0.6, arm_answer=4, arm_answer_time=0.61,
                we_sent_arm=True)
    assert arming_action(m) == "set_mode"
    assert arming_action(replace(m, now=1.35, last_mode_request=1.3)) == "wait"
    # GUIDED, refused 0.9 s ago: the retry period runs; reported armable: ARM at once
    r = replace(m, now=1.5, mode=15, last_mode_request=1.3)
    assert arming_action(r) == "wait"
    assert arming_action(replace(r, armable=True)) == "arm"
    # accepted: wait for the heartbeat; armed in MANUAL after our ARM: disarm it
    ok = replace(r, now=3.0, last_arm_request=2.7, arm_answer=0, arm_answer_time=2.75)
    assert arming_action(ok) == "wait"
    assert arming_action(replace(ok, armed=True, mode=0)) == "disarm"
    assert arming_action(replace(ok, armed=True)) == "done"


def test_arm_reasons_texts_and_states_in_words() -> None:
    assert arm_reason("Arm: AHRS: waiting for home") == "AHRS: waiting for home"
    assert arm_reason("PreArm: AHRS: waiting for home") == "AHRS: waiting for home"
    assert arm_reason("GPS 1: detected u-blox") is None and arm_reason("Arm: ") is None
    ev = [(0.0, "Accels inconsistent"), (10.0, "AHRS: waiting for home"), (12.0, "Gyros inconsistent"),
          (14.0, "AHRS: waiting for home"), (14.1, "AHRS: not using configured AHRS type")]
    # the last burst, distinct, newest first; what was last heard 14 s before the newest is gone
    assert recent_reasons(ev, now=15.0) == ["AHRS: not using configured AHRS type", "AHRS: waiting for home",
                                            "Gyros inconsistent"]
    assert recent_reasons(ev, now=40.0)[0] == "AHRS: not using configured AHRS type (26 s ago)"
    assert recent_reasons(ev, now=15.0, limit=1) == ["AHRS: not using configured AHRS type"]
    assert recent_reasons([], now=1.0) == []
    booting = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_CONST_POS_MODE
    assert ekf_summary(booting) == "attitude, velocity; no horizontal position (constant-position mode)"
    assert ekf_summary(EKF_UNINITIALIZED) == "not initialised" and ekf_summary(None) == "not reported"
    assert ekf_summary(EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS) == (
        "attitude, velocity, position (absolute)")
    # Rover's own rule: disarmed a predicted position will do; armed it needs one, out of constant-position
    assert not ekf_has_position(booting) and ekf_has_position(EKF_ATTITUDE | EKF_PRED_POS_HORIZ_REL)
    assert not ekf_has_position(EKF_ATTITUDE | EKF_PRED_POS_HORIZ_ABS, armed=True)
    assert ekf_has_position(EKF_ATTITUDE | EKF_POS_HORIZ_REL, armed=True)
    assert not ekf_has_position(EKF_ATTITUDE | EKF_POS_HORIZ_REL | EKF_CONST_POS_MODE, armed=True)
    assert gps_summary(3, 10) == "3D fix, 10 satellites" and gps_summary(1, 0) == "no fix, 0 satellites"
    assert gps_summary(0, 0) == "no GPS" and gps_summary(None, None) == "not reported"
    line = ConnectProgress("pre-arm wait", 12.34, 12.0, 90.0, "GUIDED, disarmed").line()
    assert line == "[ 12.3 s] pre-arm wait (12/90 s): GUIDED, disarmed"


def test_the_timeout_names_the_refusal_reason_not_the_last_text(udp_rover) -> None:
    """The first failure of a real Rover from power-on: every refusal was followed by boot chatter,
    and the error named the chatter ('GPS 1: detected u-blox'), not why it refused."""
    rover, base = udp_rover(refuse_arm=10**6, after_refusal="GPS 1: detected u-blox")
    with pytest.raises(BaseError) as e:
        base.connect(timeout=3.0, arm_timeout=1.0)
    msg = str(e.value)
    assert base.recent_statustext[-1] == "GPS 1: detected u-blox"  # the last text is the chatter...
    assert "vehicle says: EKF3 waiting for GPS" in msg  # ...the error names the reason
    assert "within 1 s of pre-arm wait" in msg and "--arm-timeout" in msg
    assert "EKF: not reported" in msg and "GPS: not reported" in msg  # this vehicle sends neither
    assert not rover.armed


def test_a_mode_reset_after_guided_is_asked_again_and_it_arms_only_in_guided(udp_rover) -> None:
    """The second failure: GUIDED accepted during the boot, then the boot's end put the vehicle in
    MANUAL, where it arms earlier than in GUIDED; the driver armed it in MANUAL. Now it asks for GUIDED
    again and arms only there."""
    rover, base = udp_rover(mode=16, reset_to_manual_at=0.6, guided_arm_after=1.5)
    base.mode_retry_period = 0.2
    phases: list[str] = []
    base.connect(timeout=3.0, arm_timeout=8.0, on_progress=lambda p: phases.append(p.phase))
    try:
        # armed in GUIDED, never left armed in MANUAL. (An ARM can cross the mode change on the wire:
        # sent while the newest heartbeat said GUIDED, it reaches a vehicle in MANUAL. MAVLink has no
        # "arm only in GUIDED"; the driver decides on the freshest state, and if it finds the vehicle
        # armed in another mode after its own ARM, it disarms it at once.)
        assert rover.arms and rover.arms[-1][1] == GUIDED and rover.arms[-1][0] >= 1.5
        for _t, mode in rover.arms[:-1]:
            assert mode == MANUAL
            disarms = [c for c in rover.commands(400) if c[0] == 0.0]
            assert disarms, "armed in MANUAL and never disarmed"
        assert base.status.ready and base.mode == "GUIDED"
        guided = [c for c in rover.commands(176) if int(c[1]) == GUIDED]
        assert len(guided) >= 2  # asked again after the reset
        assert phases[:3] == ["link", "vehicle found", "telemetry"] and phases[-1] == "armed"
        i = phases.index("pre-arm wait")
        assert "mode GUIDED" in phases[i:]  # the reset sent it back to the mode phase
    finally:
        base.close()


def test_left_guided_while_armed_no_setpoint_follows_and_close_leaves_it_to_the_pilot(udp_rover) -> None:
    rover, base = udp_rover()
    base.connect(timeout=5.0)
    drive(base, 0.4, 0.0, 0.3)
    with rover.lock:
        rover.mode = MANUAL  # the pilot's switch, the vehicle still armed
    end = time.monotonic() + 3.0
    while base.status.ready and time.monotonic() < end:
        base.send_velocity(0.4, 0.0)
        base.poll(base.keepalive_period)
    seen = time.monotonic()
    fault = [f for f in base.status.faults if "left GUIDED" in f]
    assert fault and "while armed: now MANUAL" in fault[0] and "setpoints stopped" in fault[0]
    drive(base, 0.4, 0.0, 0.5)
    assert rover.received("SET_POSITION_TARGET_LOCAL_NED", since=seen) == []
    assert rover.commands(176, since=seen) == []  # and GUIDED is not asked for again
    t = time.monotonic()
    base.close()
    assert rover.armed and rover.commands(400, since=t) == []  # not disarmed behind the pilot's back


class OffsetClock(Clock):
    """The wall clock 1000 s later (monotonic) and a day later (stamps): what the base reads must move."""

    def monotonic(self) -> float:
        return super().monotonic() + 1000.0

    def time_ns(self) -> int:
        return super().time_ns() + 86_400 * 10**9


def test_the_base_reads_time_through_its_clock(udp_rover) -> None:
    rover, _ = udp_rover()
    base = fast_base(f"udpout:127.0.0.1:{rover.end.port}", clock=OffsetClock())
    base.connect(timeout=5.0)
    try:
        drive(base, 0.1, 0.0, 0.3)
        day = 86_400 * 10**9
        assert base.status.stamp_ns > time.time_ns() + day - 60 * 10**9
        assert base.odometry is not None and base.odometry.stamp_ns > time.time_ns() + day - 60 * 10**9
    finally:
        base.close()


@pytest.mark.parametrize("path", ["robot_driver/mavlink.py", "sim_hw/fake_rover.py"])
def test_no_direct_reads_of_the_time_module(path) -> None:
    """The clock rule on the source: no time.monotonic / time.time / time.sleep / time.time_ns."""
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).resolve().parent.parent / path).read_text())
    bad = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
           and n.value.id == "time" and n.attr in ("monotonic", "time", "sleep", "time_ns", "perf_counter")]
    assert not bad, f"{path}: direct time reads at lines {bad}"
