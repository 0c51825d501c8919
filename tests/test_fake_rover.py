"""The fake MAVLink rover, checked with MAVLink 2 frames packed and parsed here by hand (struct, X.25
CRC with CRC_EXTRA, SHA-256 signatures), over real UDP / TCP sockets and a pseudo-terminal."""

from __future__ import annotations

import hashlib
import os
import re
import socket
import struct
import threading
import time
from pathlib import Path

import pytest
import serial

from sim_hw import sonar as sn
from sim_hw.fake_rover import SITL_BOOT, FakeRover, RoverBoot, RoverSensors
from sim_hw.world import DiffDriveWorld, WorldConfig

# --------------------------------------------------------------------------- the test's own MAVLink 2

# message id: (CRC_EXTRA, struct format in wire order)
MSGS = {
    0: (50, "<IBBBBB"),  # HEARTBEAT custom_mode type autopilot base_mode system_status mavlink_version
    11: (89, "<IBB"),  # SET_MODE custom_mode target_system base_mode
    30: (39, "<Iffffff"),  # ATTITUDE
    32: (185, "<Iffffff"),  # LOCAL_POSITION_NED
    76: (152, "<fffffffHBBB"),  # COMMAND_LONG p1..p7 command target_system target_component confirmation
    77: (143, "<HBBiBB"),  # COMMAND_ACK command result progress result_param2 target_system target_component
    82: (49, "<I4f4fBBB"),  # SET_ATTITUDE_TARGET time q[4] roll/pitch/yaw rates thrust ts tc type_mask
    84: (143, "<IfffffffffffHBBB"),  # SET_POSITION_TARGET_LOCAL_NED
    253: (83, "<B50sHB"),  # STATUSTEXT severity text id chunk_seq
    1: (124, "<IIIHHhHHHHHHbIII"),  # SYS_STATUS
    24: (24, "<QiiiHHHHBB"),  # GPS_RAW_INT time_usec lat lon alt eph epv vel cog fix_type satellites
    193: (71, "<fffffH"),  # EKF_STATUS_REPORT variances (velocity, pos_h, pos_v, compass, terrain) flags
    147: (154, "<iihHhBBBbiBHBI"),  # BATTERY_STATUS (first 10 voltages folded in below)
    # DISTANCE_SENSOR time min max current (cm) type id orientation covariance hfov vfov q[4] signal_quality
    132: (85, "<IHHHBBBBff4fB"),
    # OBSTACLE_DISTANCE time_usec distances[72] (cm) min max sensor_type increment increment_f offset frame
    330: (23, "<Q72HHHBBffB"),
}


def x25(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def test_x25_matches_the_standard_check_value():
    assert x25(b"123456789") == 0x6F91  # CRC-16/MCRF4XX


class Mav:
    """A hand-written MAVLink 2 endpoint: system 255 (a GCS) by default."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None) -> None:
        self.sysid, self.compid, self.seq, self.key = sysid, compid, 0, key
        self.buf = bytearray()
        self.bad = 0
        self.signed_seen = 0
        self.ts = int((time.time() - 1420070400) * 1e5)

    def pack(self, msgid: int, *fields, crc_extra: int | None = None, sign: bool | None = None) -> bytes:
        extra, fmt = MSGS[msgid]
        payload = struct.pack(fmt, *fields).rstrip(b"\0") or b"\0"
        sign = self.key is not None if sign is None else sign
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 1 if sign else 0, 0, self.seq & 0xFF, self.sysid,
                          self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq += 1
        crc = x25(hdr[1:] + payload)
        crc = x25(bytes([extra if crc_extra is None else crc_extra]), crc)
        frame = hdr + payload + struct.pack("<H", crc)
        if sign:
            self.ts += 1
            link_ts = bytes([0]) + self.ts.to_bytes(6, "little")
            frame += link_ts + hashlib.sha256(self.key + frame + link_ts).digest()[:6]
        return frame

    def parse(self, data: bytes) -> list[tuple[int, int, int, tuple]]:
        """(msgid, sysid, compid, fields) of every valid frame; junk and bad CRCs are counted, skipped."""
        self.buf += data
        out = []
        b = self.buf
        while True:
            i = b.find(b"\xfd")
            if i < 0:
                b.clear()
                return out
            del b[:i]
            if len(b) < 10:
                return out
            n, incompat = b[1], b[2]
            total = 12 + n + (13 if incompat & 1 else 0)
            if len(b) < total:
                return out
            msgid = b[7] | (b[8] << 8) | (b[9] << 16)
            if msgid not in MSGS:
                del b[:total]
                continue
            extra, fmt = MSGS[msgid]
            crc = x25(bytes(b[1 : 10 + n]))
            crc = x25(bytes([extra]), crc)
            if crc != struct.unpack_from("<H", b, 10 + n)[0]:
                self.bad += 1
                del b[:1]
                continue
            if incompat & 1:
                sig = bytes(b[12 + n : total])
                if self.key is not None:
                    want = hashlib.sha256(self.key + bytes(b[: 12 + n]) + sig[:7]).digest()[:6]
                    assert sig[7:] == want, "bad signature from the fake"
                self.signed_seen += 1
            size = struct.calcsize(fmt)
            payload = bytes(b[10 : 10 + n]).ljust(size, b"\0")[:size]
            out.append((msgid, b[5], b[6], struct.unpack(fmt, payload)))
            del b[:total]


class Conn:
    """A client over UDP (udpout to the fake's port), TCP or a pyserial pty, with a Mav codec."""

    def __init__(self, kind: str, where, key: bytes | None = None, sysid: int = 255) -> None:
        self.kind = kind
        self.mav = Mav(sysid=sysid, key=key)
        self.got: list[tuple[int, int, int, tuple]] = []
        if kind == "udp":
            self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.addr = ("127.0.0.1", where)
        elif kind == "tcp":
            self.s = socket.create_connection(("127.0.0.1", where))
        else:
            self.s = serial.serial_for_url(where, baudrate=57600, timeout=0.05)

    def send(self, frame: bytes) -> None:
        if self.kind == "udp":
            self.s.sendto(frame, self.addr)
        elif self.kind == "tcp":
            self.s.sendall(frame)
        else:
            self.s.write(frame)

    def heartbeat(self) -> None:
        self.send(self.mav.pack(0, 0, 6, 8, 0, 0, 3))  # GCS, autopilot INVALID

    def command(self, cmd: int, *params: float, sign: bool | None = None, crc_extra: int | None = None):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.pack(76, *p, cmd, 1, 1, 0, sign=sign, crc_extra=crc_extra))

    def setpoint(self, frame: int, mask: int, vx: float = 0.0, vy: float = 0.0, yaw: float = 0.0,
                 yaw_rate: float = 0.0, x: float = 0.0, y: float = 0.0) -> None:
        self.send(self.mav.pack(84, 0, x, y, 0, vx, vy, 0, 0, 0, 0, yaw, yaw_rate, mask, 1, 1, frame))

    def read(self, duration: float) -> list[tuple[int, int, int, tuple]]:
        end = time.monotonic() + duration
        new = []
        while time.monotonic() < end:
            left = max(0.001, end - time.monotonic())
            if self.kind == "pty":
                self.s.timeout = min(left, 0.05)
                data = self.s.read(max(1, self.s.in_waiting))
            else:
                self.s.settimeout(min(left, 0.05))
                try:
                    data = self.s.recv(65536)
                except TimeoutError:
                    data = b""
            new += self.mav.parse(data)
        self.got += new
        return new

    def wait(self, msgid: int, pred=lambda f: True, timeout: float = 2.0) -> tuple:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.read(0.05):
                if m[0] == msgid and pred(m[3]):
                    return m[3]
        raise AssertionError(f"no message {msgid} matching within {timeout} s")

    def ack(self, cmd: int, timeout: float = 2.0) -> int:
        return self.wait(77, lambda f: f[0] == cmd, timeout)[1]

    def texts(self) -> list[str]:
        return [m[3][1].rstrip(b"\0").decode() for m in self.got if m[0] == 253]

    def close(self) -> None:
        self.s.close()


ARM, DO_SET_MODE, SET_INTERVAL = 400, 176, 511
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4
GUIDED, HOLD, MANUAL = 15, 4, 0
VEL_YAWRATE = 1511

FAST = dict(slip_std=0.0, encoder_noise_std=0.0, max_acc_v=4.0, max_dec_v=4.0, max_acc_w=20.0,
            max_dec_w=20.0, max_v=1.5, max_w=6.0, max_wheel_speed=3.0)


@pytest.fixture
def rover():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakeRover(world, udp_port=0, ready_delay=0.6, log=lambda m: None) as r:
        c = Conn("udp", r.udp_port)
        c.heartbeat()
        try:
            yield r, world, c
        finally:
            c.close()


def ready_guided_armed(c: Conn) -> None:
    c.command(DO_SET_MODE, 1, GUIDED)
    assert c.ack(DO_SET_MODE) == ACCEPTED
    c.wait(0, lambda f: f[4] != 1, timeout=3.0)  # system_status no longer BOOT: ready
    c.command(ARM, 1)
    assert c.ack(ARM) == ACCEPTED


# --------------------------------------------------------------------------- tests


def test_heartbeat_identity_and_arming_refused_until_ready(rover):
    r, world, c = rover
    hb = c.wait(0)
    custom, typ, autopilot, base, _status, _ver = hb
    assert (typ, autopilot, custom) == (10, 3, MANUAL) and base & 1 and not base & 0x80
    assert {(m[1], m[2]) for m in c.got if m[0] == 0} == {(1, 1)}
    c.command(ARM, 1)
    assert c.ack(ARM) == FAILED
    # an arming attempt's reasons say "Arm: ", as ArduPilot's checks do while it tries to arm
    assert "Arm: Accels inconsistent" in c.texts() and not any(t.startswith("PreArm") for t in c.texts())
    c.wait(0, lambda f: f[4] == 3, timeout=3.0)  # STANDBY: ready
    c.command(ARM, 1)
    assert c.ack(ARM) == ACCEPTED
    assert c.wait(0, lambda f: f[3] & 0x80)[4] == 4  # SAFETY_ARMED, ACTIVE
    c.command(ARM, 1)
    assert c.ack(ARM) == ACCEPTED  # already armed
    c.command(ARM, 0)
    assert c.ack(ARM) == ACCEPTED and not r.armed
    c.command(12345)
    assert c.ack(12345) == UNSUPPORTED


def test_mode_changes_and_the_armed_guided_gotcha():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakeRover(world, udp_port=0, ready_delay=30.0, log=lambda m: None) as r:
        c = Conn("udp", r.udp_port)
        c.heartbeat()
        c.command(DO_SET_MODE, 1, GUIDED)  # disarmed: any mode goes, even before ready
        assert c.ack(DO_SET_MODE) == ACCEPTED
        assert c.wait(0, lambda f: f[0] == GUIDED)[3] & 0x08  # GUIDED_ENABLED flag
        c.send(c.mav.pack(11, HOLD, 1, 1))  # SET_MODE message → COMMAND_ACK with command 11
        assert c.ack(11) == ACCEPTED
        c.wait(0, lambda f: f[0] == HOLD)
        c.command(ARM, 1, 2989)  # forced arm before ready
        assert c.ack(ARM) == ACCEPTED
        c.command(DO_SET_MODE, 1, GUIDED)  # armed, no position: refused
        assert c.ack(DO_SET_MODE) == FAILED
        c.command(DO_SET_MODE, 0, GUIDED)  # no CUSTOM_MODE_ENABLED flag
        assert c.ack(DO_SET_MODE) == UNSUPPORTED
        c.command(DO_SET_MODE, 1, 2)  # 2 (LEARNING) is not a mode of this version
        assert c.ack(DO_SET_MODE) == FAILED
        assert r.mode == HOLD
        c.close()


def test_guided_velocity_and_clockwise_yaw_rate_drive_the_ground_truth(rover):
    r, world, c = rover
    # before GUIDED: setpoints are ignored
    for _ in range(5):
        c.setpoint(8, VEL_YAWRATE, vx=0.5)
        c.read(0.1)
    assert world.true_pose == (0.0, 0.0, 0.0)
    ready_guided_armed(c)
    for _ in range(10):
        c.setpoint(8, VEL_YAWRATE, vx=0.5, yaw_rate=0.5)  # +0.5 = clockwise
        c.read(0.1)
    x, y, th = world.true_pose
    assert x > 0.2 and th < -0.25 and y < 0  # forward, turning right
    assert world.target_velocity == (pytest.approx(0.5), pytest.approx(-0.5))
    # MAVSDK's mask 1479 works too; speed is clamped to WP_SPEED (1 m/s)
    c.setpoint(8, 1479, vx=5.0)
    c.read(0.2)
    assert world.target_velocity == (pytest.approx(1.0), pytest.approx(0.0))
    # reverse with a yaw rate
    c.setpoint(8, VEL_YAWRATE, vx=-0.3, yaw_rate=0.0)
    c.read(0.2)
    assert world.target_velocity[0] == pytest.approx(-0.3)
    # yaw rate only: turn in place, counter-clockwise for a negative rate
    c.setpoint(8, 0b0000_0101_1111_1111, yaw_rate=-1.0)
    c.read(0.2)
    assert world.target_velocity == (pytest.approx(0.0), pytest.approx(1.0))
    # SET_ATTITUDE_TARGET: thrust x WP_SPEED, body yaw rate clockwise positive
    c.send(c.mav.pack(82, 0, 1, 0, 0, 0, 0, 0, -0.4, 0.5, 1, 1, 0b011))
    c.read(0.2)
    assert world.target_velocity == (pytest.approx(0.5), pytest.approx(0.4))


def test_setpoints_without_accel_ignore_bits_or_in_other_frames_are_refused(rover):
    r, world, c = rover
    ready_guided_armed(c)
    c.setpoint(8, 1511 & ~64, vx=0.5)
    chunks = []
    end = time.monotonic() + 2
    while len(chunks) < 2 and time.monotonic() < end:
        chunks += [m[3] for m in c.read(0.05) if m[0] == 253]
    sev, text, sid, seq = zip(*chunks[:2], strict=True)
    assert sid[0] == sid[1] != 0 and seq == (0, 1)
    full = b"".join(t.rstrip(b"\0") for t in text).decode()
    assert full == "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask"
    c.setpoint(12, VEL_YAWRATE, vx=0.5)  # MAV_FRAME_BODY_FRD: silently dropped
    c.read(0.3)
    assert world.target_velocity == (0.0, 0.0) and world.true_pose.x == 0.0


@pytest.mark.slow
def test_guided_setpoint_timeout_stops_after_3_s_and_stays_guided(rover):
    r, world, c = rover
    ready_guided_armed(c)
    c.setpoint(8, VEL_YAWRATE, vx=0.4)
    t_last = time.monotonic()
    c.read(2.0)
    assert world.target_velocity[0] == pytest.approx(0.4)
    c.wait(253, lambda f: f[1].startswith(b"target not received last 3secs"), timeout=2.5)
    waited = time.monotonic() - t_last
    assert 2.8 < waited < 4.0
    c.read(0.2)
    assert world.target_velocity == (0.0, 0.0) and r.mode == GUIDED
    c.setpoint(8, VEL_YAWRATE, vx=0.2)  # streaming again simply resumes
    c.read(0.3)
    assert world.target_velocity[0] == pytest.approx(0.2)


def test_message_intervals_local_position_and_odometry_denied(rover):
    r, world, c = rover
    c.read(1.2)
    assert not [m for m in c.got if m[0] == 32]  # not in the default stream
    assert [m for m in c.got if m[0] == 30] and [m for m in c.got if m[0] == 1]
    c.command(SET_INTERVAL, 331, 100000)  # ODOMETRY: ArduPilot does not send it
    assert c.ack(SET_INTERVAL) == DENIED
    c.read(0.1)
    assert "No ap_message for mavlink id (331)" in c.texts()
    c.command(SET_INTERVAL, 32, 50000)  # LOCAL_POSITION_NED at 20 Hz
    assert c.ack(SET_INTERVAL) == ACCEPTED
    got = [m for m in c.read(1.0) if m[0] == 32]
    assert 14 <= len(got) <= 26
    ready_guided_armed(c)
    for _ in range(8):
        c.setpoint(8, VEL_YAWRATE, vx=0.5, yaw_rate=0.0)
        c.read(0.1)
    lp = c.wait(32)
    assert lp[1] > 0.1 and abs(lp[2]) < 0.01 and lp[4] == pytest.approx(0.5, abs=0.05)  # north = boot heading
    c.setpoint(8, VEL_YAWRATE, vx=0.0, yaw_rate=0.8)
    c.read(0.6)
    att = c.wait(30)
    assert att[3] > 0.2 and att[6] == pytest.approx(0.8, abs=0.05)  # yaw clockwise from north
    c.command(SET_INTERVAL, 32, -1)
    assert c.ack(SET_INTERVAL) == ACCEPTED
    c.read(0.2)
    assert not [m for m in c.read(0.5) if m[0] == 32]


def test_corrupt_frames_get_no_answer(rover):
    r, world, c = rover
    good = c.mav.pack(76, 1, 0, 0, 0, 0, 0, 0, ARM, 1, 1, 0)
    flipped = bytearray(good)
    flipped[12] ^= 0x10
    c.send(bytes(flipped))
    c.command(ARM, 1, crc_extra=151)  # wrong CRC_EXTRA: a definition mismatch
    c.read(0.5)
    assert not [m for m in c.got if m[0] == 77]
    assert r.status()["rx_errors"] >= 2
    c.send(b"Init Gyro***" + good)  # junk before a good frame
    assert c.ack(ARM) == FAILED  # answered (not ready yet)


@pytest.mark.slow
def test_gcs_heartbeat_failsafe_to_hold_and_it_stays_in_hold():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakeRover(world, udp_port=0, ready_delay=0.2, gcs_failsafe=True, fs_gcs_timeout=1.0,
                   fs_timeout=0.5, log=lambda m: None) as r:
        c = Conn("udp", r.udp_port)
        c.heartbeat()
        ready_guided_armed(c)
        t_hb = time.monotonic()
        c.heartbeat()
        # setpoints keep coming, heartbeats stop
        while r.mode == GUIDED and time.monotonic() - t_hb < 4:
            c.setpoint(8, VEL_YAWRATE, vx=0.3)
            c.read(0.1)
        assert r.mode == HOLD and 1.3 < time.monotonic() - t_hb < 2.8
        c.read(0.3)
        assert world.target_velocity == (0.0, 0.0)
        c.heartbeat()
        c.wait(253, lambda f: f[1].startswith(b"GCS Failsafe Cleared"))
        assert c.wait(0)[0] == HOLD
        c.close()


def test_signing_drops_unsigned_frames_and_signs_its_own():
    key = hashlib.sha256(b"omniservo test key").digest()
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakeRover(world, tcp_port=0, ready_delay=0.0, signing_key=key, log=lambda m: None) as r:
        c = Conn("tcp", r.tcp_port, key=key)
        c.wait(0)
        assert c.mav.signed_seen >= 1  # and every signature checked out in parse()
        c.command(ARM, 1, sign=False)
        c.read(0.5)
        assert not [m for m in c.got if m[0] == 77]
        wrong = Mav(key=bytes(32))
        # older than ours: pymavlink's verifier records a new stream's timestamp before it checks the
        # hash, so a forged frame with a newer timestamp would also lock the right key out for a while
        wrong.ts = c.mav.ts - 1000
        c.send(wrong.pack(76, 1, 0, 0, 0, 0, 0, 0, ARM, 1, 1, 0))
        c.read(0.5)
        assert not [m for m in c.got if m[0] == 77]
        c.command(ARM, 1)
        assert c.ack(ARM) == ACCEPTED
        c.close()


def test_tcp_and_pty_links(tmp_path):
    world = DiffDriveWorld(WorldConfig(**FAST))
    link = tmp_path / "ttyROVER"
    with FakeRover(world, tcp_port=0, symlink=str(link), ready_delay=0.0, log=lambda m: None) as r:
        assert os.path.islink(link)
        t = Conn("tcp", r.tcp_port)
        assert t.wait(0)[1] == 10
        t.command(DO_SET_MODE, 1, HOLD)
        assert t.ack(DO_SET_MODE) == ACCEPTED
        t.close()
        p = Conn("pty", str(link))
        assert p.wait(0, lambda f: f[0] == HOLD)[1] == 10
        p.command(ARM, 1)
        assert p.ack(ARM) == ACCEPTED
        p.close()
        t2 = Conn("tcp", r.tcp_port)  # a new TCP client after the first left
        assert t2.wait(0)[3] & 0x80
        t2.close()


def test_a_client_that_stops_reading_neither_blocks_nor_deafens_the_fake():
    """A hung ground station on a pty: it reads nothing, the line fills, the fake drops the telemetry
    that does not fit, still obeys what it hears, and ``stop()`` ends its loop at once."""
    world = DiffDriveWorld(WorldConfig(**FAST))
    fast = {0: 100.0, 1: 100.0, 30: 100.0, 147: 100.0, 32: 100.0}  # about 20 kB/s of telemetry
    r = FakeRover(world, pty=True, ready_delay=0.0, stream_rates=fast, log=lambda m: None)
    r.start()
    c = Conn("pty", r.pty_path)
    try:
        assert c.wait(0)[1] == 10  # it talks; from here on the client reads nothing
        deadline = time.monotonic() + 30.0
        while r.links[0].dropped_tx == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert r.links[0].dropped_tx > 0, "the pty never filled"
        c.command(DO_SET_MODE, 1, HOLD)
        deadline = time.monotonic() + 5.0
        while r.mode != HOLD and time.monotonic() < deadline:
            time.sleep(0.01)
        assert r.mode == HOLD
        dropped = r.links[0].dropped_tx
        time.sleep(0.3)
        assert r.links[0].dropped_tx > dropped and r.running
    finally:
        t = threading.Thread(target=r.stop, daemon=True)
        t.start()
        t.join(5.0)
        c.close()
    assert not t.is_alive(), "stop() blocked"
    assert not r.running


# --------------------------------------------------------------------------- the boot, from power-on

INITIALISING, RUN_PREARM_CHECKS = 16, 401
PREARM_BIT, TEMPORARILY_REJECTED = 0x10000000, 1


def _sys_status(c: Conn, timeout: float = 3.0) -> tuple:
    return c.wait(1, timeout=timeout)


@pytest.mark.slow
def test_the_boot_initialising_then_manual_resetting_a_guided_asked_for_during_it():
    boot = RoverBoot(initialising_s=1.5, manual_arm_s=2.0, prearm_s=3.5, prearm_report_s=30.0)
    with FakeRover(DiffDriveWorld(WorldConfig(**FAST)), udp_port=0, boot=boot, log=lambda m: None) as r:
        c = Conn("udp", r.udp_port)
        c.heartbeat()
        assert c.wait(0)[0] == INITIALISING
        c.command(ARM, 1)
        assert c.ack(ARM) == FAILED and "Arm: System not initialised" in c.texts()
        c.command(DO_SET_MODE, 1, GUIDED)  # accepted during the boot, and shown at once
        assert c.ack(DO_SET_MODE) == ACCEPTED
        c.read(0.1)
        assert r._now() < boot.initialising_s, "the machine is too slow for this boot"
        assert [m for m in c.got if m[0] == 0][-1][3][0] == GUIDED  # a heartbeat on the change
        # the end of the boot: "Flight mode change failed", then INITIAL_MODE (MANUAL)
        c.wait(0, lambda f: f[0] == MANUAL, timeout=3.0)
        texts = c.texts()
        assert texts.index("Flight mode change failed") < texts.index("ArduPilot Ready")
        c.command(ARM, 1)  # the IMUs still settle: no arming in any mode
        assert c.ack(ARM) == FAILED and "Arm: Accels inconsistent" in c.texts()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and r._now() < boot.manual_arm_s:
            c.read(0.05)
        # MANUAL arms before GUIDED can: GUIDED needs a position
        c.command(DO_SET_MODE, 1, GUIDED)
        assert c.ack(DO_SET_MODE) == ACCEPTED
        n = len(c.texts())
        c.command(ARM, 1)
        assert c.ack(ARM) == FAILED
        assert [t for t in c.texts()[n:] if t.startswith("Arm: AHRS")]
        c.command(DO_SET_MODE, 1, MANUAL)
        assert c.ack(DO_SET_MODE) == ACCEPTED
        c.command(ARM, 1)
        assert c.ack(ARM) == ACCEPTED and r.arm_events[-1][1] == MANUAL
        assert r.arm_events[-1][0] < boot.prearm_s
        c.close()


@pytest.mark.slow
def test_prearm_state_in_sys_status_ekf_report_gps_and_run_prearm_checks():
    boot = RoverBoot(initialising_s=0.5, manual_arm_s=0.6, prearm_s=3.0, prearm_report_s=0.5)
    with FakeRover(DiffDriveWorld(WorldConfig(**FAST)), udp_port=0, boot=boot, log=lambda m: None) as r:
        c = Conn("udp", r.udp_port)
        c.heartbeat()
        for msg_id in (1, 24, 193):  # SYS_STATUS, GPS_RAW_INT, EKF_STATUS_REPORT at 10 Hz
            c.command(SET_INTERVAL, msg_id, 100_000)
            assert c.ack(SET_INTERVAL) == ACCEPTED
        assert c.wait(193)[5] == 1024  # EKF_STATUS_REPORT: uninitialised while INITIALISING
        c.wait(0, lambda f: f[0] == MANUAL, timeout=3.0)
        c.command(DO_SET_MODE, 1, GUIDED)
        assert c.ack(DO_SET_MODE) == ACCEPTED
        c.read(0.15)
        status = _sys_status(c)  # present, enabled, health
        assert r._now() < boot.prearm_s, "the machine is too slow for this boot"
        assert status[0] & PREARM_BIT and status[1] & PREARM_BIT and not status[2] & PREARM_BIT
        ekf = c.wait(193)[5]
        assert ekf & 1 and ekf & 128 and not ekf & (8 | 16)  # attitude, constant-position, no position
        assert c.wait(24)[8] <= 1  # GPS_RAW_INT: no fix yet
        n = len(c.texts())
        c.command(RUN_PREARM_CHECKS)
        assert c.ack(RUN_PREARM_CHECKS) == ACCEPTED
        assert any(t.startswith("PreArm: AHRS") for t in c.texts()[n:])
        c.read(0.6)  # and unasked every prearm_report_s while they fail
        assert sum(t.startswith("PreArm: ") for t in c.texts()) >= 2
        c.wait(0, lambda f: f[4] == 3, timeout=3.0)  # STANDBY: the EKF has a position
        assert _sys_status(c)[2] & PREARM_BIT
        assert c.wait(193)[5] & 16 and c.wait(24)[8] == 3  # position (absolute), 3D fix
        assert {"EKF3 IMU0 is using GPS", "AHRS: EKF3 active"} <= set(c.texts())
        c.command(ARM, 1)
        assert c.ack(ARM) == ACCEPTED and r.arm_events == [(pytest.approx(r.arm_events[0][0]), GUIDED)]
        c.command(RUN_PREARM_CHECKS)
        assert c.ack(RUN_PREARM_CHECKS) == TEMPORARILY_REJECTED  # armed
        t = r.pilot_set_mode("MANUAL")  # the pilot's switch: a heartbeat at once, still armed
        hb = c.wait(0, lambda f: f[0] == MANUAL, timeout=0.5)
        assert hb[3] & 0x80 and r.mode_changes[-1] == (t, GUIDED, MANUAL, "pilot")
        c.close()


def test_the_first_model_without_a_boot_and_the_boot_s_checks():
    r = FakeRover(DiffDriveWorld(WorldConfig(**FAST)), udp_port=0, ready_delay=0.7, log=lambda m: None)
    try:
        assert r.mode == MANUAL and r.boot.initialising_s == 0 and r.boot.manual_arm_s == 0.7
    finally:
        r.stop()
    assert RoverBoot.from_value("sitl") == SITL_BOOT and SITL_BOOT.prearm_s == 41.0
    assert RoverBoot.from_value({"prearm_s": 5}).prearm_s == 5
    for bad, what in (({"prearm": 3}, "unknown field(s) prearm"), ({"prearm_s": -1}, "prearm_s"),
                      ({"manual_arm_s": 9}, "initialising_s <= manual_arm_s <= prearm_s"),
                      ({"prearm_s": "soon"}, "prearm_s"), ({"prearm_report_s": 0}, "prearm_report_s"),
                      ("fast", "'sitl'"), ([1], "mapping")):
        with pytest.raises(ValueError, match=re.escape(what)) as e:
            RoverBoot.from_value(bad, "s.yaml: field 'rover_boot'")
        assert str(e.value).startswith("s.yaml: field 'rover_boot'")
    assert [SITL_BOOT.phase(t) for t in (0.5, 10, 30, 45)] == ["initialising", "settling", "no position",
                                                                 "ready"]


def test_a_scenario_sets_the_rover_boot(tmp_path):
    import yaml

    from sim_hw.scenario import ScenarioError, load_scenario

    root = Path(__file__).resolve().parent.parent
    d = yaml.safe_load((root / "config/scenarios/close_start.yaml").read_text())
    assert load_scenario(root / "config/scenarios/close_start.yaml").rover_boot is None  # SIL stays fast
    p = tmp_path / "boot.yaml"
    p.write_text(yaml.safe_dump({**d, "camera": str(root / "config/cameras" / (d["camera"] + ".yaml")),
                                 "rover_boot": {"initialising_s": 1, "manual_arm_s": 2, "prearm_s": 40}}))
    assert load_scenario(p).rover_boot == RoverBoot(1, 2, 40)
    p.write_text(yaml.safe_dump({**d, "camera": str(root / "config/cameras" / (d["camera"] + ".yaml")),
                                 "rover_boot": {"prearm_s": -2}}))
    with pytest.raises(ScenarioError, match=re.escape(f"{p}: field 'rover_boot': prearm_s")):
        load_scenario(p)


# --------------------------------------------------------------------------- range sensors and contact

BOX_AHEAD = sn.Obstacles(room=(-5, 5, -5, 5), boxes=[(1.25, 1.6, -0.5, 0.5)])  # 1.0 m from the front edge


def _sensing(**kw):
    world = DiffDriveWorld(WorldConfig(**FAST))
    log = kw.pop("log", lambda m: None)
    return FakeRover(world, udp_port=0, ready_delay=0.0, obstacles=BOX_AHEAD, log=log, **kw), world


def test_the_rangefinder_streams_when_asked_in_cm_and_reads_the_box():
    fake, _ = _sensing()
    with fake:
        c = Conn("udp", fake.udp_port)
        c.heartbeat()
        c.read(0.5)
        assert not [m for m in c.got if m[0] == 132]  # not streamed until asked
        c.command(SET_INTERVAL, 132, 50000)  # 20 Hz
        assert c.ack(SET_INTERVAL) == ACCEPTED
        got = [m for m in c.read(1.0) if m[0] == 132]
        assert len(got) >= 5
        _, src, comp, f = got[-1]
        assert (src, comp) == (1, 1)
        t, lo, hi, cur, kind, sid, orient, cov = f[:8]
        assert (lo, hi, kind, sid, orient) == (5, 800, 0, 0, 0)  # laser, id 0, facing ahead
        assert abs(cur - 100) <= 4 and cov == 1  # 1.0 m, 1 cm noise
        assert f[-1] == 100  # signal quality
        c.close()


def test_the_proximity_bridge_scans_the_front_half_with_unknown_behind_and_nothing_as_max_plus_1():
    fake, world = _sensing(sensors=RoverSensors(scan_range=(0.1, 2.0)))
    with fake:
        c = Conn("udp", fake.udp_port)
        c.heartbeat()
        got = [m for m in c.read(1.0) if m[0] == 330]
        assert len(got) >= 3  # 10 Hz, without being asked
        _, src, comp, f = got[-1]
        assert (src, comp) == (1, 196)  # MAV_COMP_ID_OBSTACLE_AVOIDANCE, routed by the autopilot
        dist, (lo, hi, _type, inc, inc_f, offset, frame) = f[1:73], f[73:80]
        assert (lo, hi, inc, frame) == (10, 200, 5, 12) and inc_f == 5.0 and offset == -90.0
        assert set(dist[37:]) == {0xFFFF}  # behind: not looked at
        assert abs(dist[18] - 125) <= 4  # element 18 = 0 deg: the box 1.25 m from the centre
        assert dist[0] == 201 and dist[36] == 201  # 90 deg left and right: nothing within 2 m
        c.close()


def test_contact_stops_the_rover_is_logged_and_only_driving_further_in_is_blocked():
    said = []
    fake, world = _sensing(log=said.append)
    with fake:
        c = Conn("udp", fake.udp_port)
        c.heartbeat()
        ready_guided_armed(c)
        end = time.monotonic() + 6.0
        while time.monotonic() < end and not fake.contacts:
            c.setpoint(8, VEL_YAWRATE, vx=0.8)
            c.read(0.05)
        assert fake.contacts == 1 and any("contact: collision" in m for m in said)
        x_hit = world.true_pose.x
        assert x_hit + 0.25 == pytest.approx(1.25, abs=0.02)
        for _ in range(10):  # still asked forward: it does not go through the box
            c.setpoint(8, VEL_YAWRATE, vx=0.8)
            c.read(0.05)
        assert world.true_pose.x <= x_hit + 0.006 and fake.contacts == 1
        for _ in range(10):  # backing away is allowed
            c.setpoint(8, VEL_YAWRATE, vx=-0.3, yaw_rate=0.001)
            c.read(0.05)
        assert world.true_pose.x < x_hit - 0.05 and not fake.contact
        c.close()
