"""The fake Pioneer, driven by an ARCOS client written here from the protocol facts (not the driver's
codec, not the fake's): over a real pseudo-terminal opened with pyserial and over TCP."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_hw import arcos_server
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.world import DiffDriveWorld, WorldConfig

# --------------------------------------------------------------------------- the test's own client


def cksum(data: bytes) -> int:
    """ARCOS checksum: big-endian 16-bit word sum, an odd last byte XORed into the low byte."""
    words = struct.unpack(f">{len(data) // 2}H", data[: len(data) // 2 * 2])
    c = sum(words) & 0xFFFF
    return c ^ data[-1] if len(data) % 2 else c


def pkt(cmd: int, arg: int | None = None) -> bytes:
    body = bytes([cmd])
    if arg is not None:
        body += bytes([0x3B if arg >= 0 else 0x1B]) + struct.pack("<H", abs(arg))
    c = cksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + struct.pack(">H", c)


def test_client_packets_match_the_reference_vectors():
    vectors = {
        (0, None): "fa fb 03 00 00 00", (1, None): "fa fb 03 01 00 01", (1, 1): "fa fb 06 01 3b 01 00 02 3b",
        (4, 1): "fa fb 06 04 3b 01 00 05 3b", (11, 300): "fa fb 06 0b 3b 2c 01 37 3c",
        (11, -200): "fa fb 06 0b 1b c8 00 d3 1b", (21, -30): "fa fb 06 15 1b 1e 00 33 1b",
        (55, None): "fa fb 03 37 00 37",
    }
    for (cmd, arg), hexs in vectors.items():
        assert pkt(cmd, arg).hex(" ") == hexs
    # VEL2 L=+10 R=-10: high byte 0x0A, low byte 0xF6 -> positive short 0x0AF6
    assert pkt(32, 0x0AF6).hex(" ") == "fa fb 06 20 3b f6 0a 16 45"
    # the fake's codec agrees with the vectors too
    assert arcos_server.frame(bytes([0x0B, 0x3B, 0x2C, 0x01])).hex(" ") == "fa fb 06 0b 3b 2c 01 37 3c"


def vel2_arg(left: int, right: int) -> int:
    short = ((left & 0xFF) << 8) | (right & 0xFF)
    return short - 0x10000 if short & 0x8000 else short


class Client:
    """Reads packets from a pyserial port or a socket and keeps the SIPs it saw."""

    def __init__(self, port) -> None:
        self.port = port
        self.buf = bytearray()

    def send(self, cmd: int, arg: int | None = None, raw: bytes | None = None) -> None:
        data = raw if raw is not None else pkt(cmd, arg)
        if isinstance(self.port, socket.socket):
            self.port.sendall(data)
        else:
            self.port.write(data)
            self.port.flush()

    def _read(self, timeout: float) -> bytes:
        if isinstance(self.port, socket.socket):
            self.port.settimeout(timeout)
            try:
                return self.port.recv(4096)
            except TimeoutError:
                return b""
        self.port.timeout = timeout
        n = max(1, self.port.in_waiting)
        return self.port.read(n)

    def packets(self, duration: float) -> list[bytes]:
        """Every valid packet's DATA received during ``duration`` s."""
        out = []
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.buf += self._read(min(0.05, max(0.001, end - time.monotonic())))
            out += self._extract()
        return out

    def wait_for(self, pred, timeout: float = 2.0) -> bytes:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.buf += self._read(0.05)
            for d in self._extract():
                if pred(d):
                    return d
        raise AssertionError("expected packet did not arrive")

    def _extract(self) -> list[bytes]:
        out = []
        b = self.buf
        while True:
            i = b.find(b"\xfa\xfb")
            if i < 0 or len(b) < i + 3:
                return out
            n = b[i + 2]
            if len(b) < i + 3 + n:
                return out
            data = bytes(b[i + 3 : i + 1 + n])
            if struct.unpack(">H", b[i + 1 + n : i + 3 + n])[0] == cksum(data):
                out.append(data)
                del b[: i + 3 + n]
            else:
                del b[: i + 1]

    def sip(self, timeout: float = 1.0) -> dict:
        return parse_sip(self.wait_for(lambda d: d[0] in (0x32, 0x33), timeout))

    def handshake(self, open_arg: int | None = 1, junk: bytes = b"WMS2\r") -> tuple[str, str, str]:
        self.send(0, raw=junk + pkt(0))
        assert self.wait_for(lambda d: True) == b"\x00"
        self.send(1)
        assert self.wait_for(lambda d: True) == b"\x01"
        self.send(2)
        d = self.wait_for(lambda d: True)
        assert d[0] == 2
        name, cls, sub = d[1:].split(b"\0")[:3]
        self.send(1, open_arg)
        return name.decode(), cls.decode(), sub.decode()


def parse_sip(d: bytes) -> dict:
    fields = struct.unpack_from("<HHhhhBHhHBB", d, 1)
    x, y, th, lv, rv, batt, stall, _control, flags, _compass, nsonar = fields
    sonar = [struct.unpack_from("<BH", d, 20 + 3 * k) for k in range(nsonar)]
    n = 20 + 3 * nsonar
    ext = d[n + 5 :]
    rotvel = struct.unpack_from("<h", ext, 3)[0] / 10.0 if len(ext) >= 5 else None
    return dict(type=d[0], x=x, y=y, th=th, lvel=lv, rvel=rv, battery=batt / 10, stall=stall, flags=flags,
                sonar=sonar, rotvel=rotvel)


# --------------------------------------------------------------------------- fixtures

FAST = dict(slip_std=0.0, encoder_noise_std=0.0, max_acc_v=2.0, max_dec_v=2.0, max_acc_w=10.0,
            max_dec_w=10.0, max_v=1.5, max_w=6.0)


@pytest.fixture
def fake_pty(tmp_path):
    world = DiffDriveWorld(WorldConfig(**FAST))
    fp = FakePioneer(world, symlink=str(tmp_path / "ttyPIONEER"), log=lambda m: None)
    with fp:
        port = serial.serial_for_url(fp.pty_path, baudrate=9600, timeout=0.1)
        try:
            yield fp, world, Client(port)
        finally:
            port.close()


def opened(client: Client, enable: bool = True) -> None:
    assert client.handshake() == ("omniservo-sim", "Pioneer", "p3dx")
    client.sip()
    if enable:
        client.send(4, 1)
        client.wait_for(lambda d: d[0] in (0x32, 0x33) and parse_sip(d)["flags"] & 1)


# --------------------------------------------------------------------------- tests


def test_handshake_sip_stream_and_motors_disabled_until_enable(fake_pty):
    fp, world, c = fake_pty
    assert c.handshake(open_arg=1) == ("omniservo-sim", "Pioneer", "p3dx")
    sips = [parse_sip(d) for d in c.packets(1.05) if d[0] in (0x32, 0x33)]
    assert 7 <= len(sips) <= 13  # 100 ms period
    assert all(s["type"] == 0x32 and s["flags"] & 1 == 0 for s in sips)
    assert sips[-1]["battery"] == pytest.approx(13.0)
    assert fp.status()["junk_bytes"] >= 5  # "WMS2\r"
    c.send(11, 300)  # VEL with motors disabled: nothing moves
    c.packets(0.4)
    assert world.true_pose.x == 0.0
    c.send(4, 1)
    c.send(11, 300)
    c.packets(1.0)
    s = c.sip()
    assert s["type"] == 0x33 and s["flags"] & 1
    assert s["lvel"] == s["rvel"] == 300
    x_true = world.true_pose.x
    assert x_true > 0.15
    # XPOS in DistConvFactor units of 0.485 mm
    assert s["x"] * 0.485 / 1000 == pytest.approx(x_true, abs=0.05)
    c.send(2, 1)  # CLOSE 1
    time.sleep(0.2)
    c.port.reset_input_buffer()
    c.buf.clear()
    assert not [d for d in c.packets(0.5) if d[0] in (0x32, 0x33)]
    assert not fp.connected
    v_after, _ = world.target_velocity
    assert v_after == 0.0


def test_reconnect_the_p2os_way_with_open_without_argument(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(2)  # CLOSE, no argument
    time.sleep(0.2)
    c.port.reset_input_buffer()
    c.buf.clear()
    assert c.handshake(open_arg=None, junk=b"") == ("omniservo-sim", "Pioneer", "p3dx")
    assert c.sip()["flags"] & 1 == 0  # motors disabled again after a new OPEN
    assert fp.sessions_opened == 2


def test_rotation_commands_turn_the_ground_truth(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(21, 30)  # RVEL +30 deg/s: counter-clockwise
    c.packets(1.0)
    s = c.sip()
    assert s["rotvel"] == pytest.approx(30.0, abs=1.0)
    # the heading a SIP reports, compared at rest (while turning, a loaded machine reads the world later
    # than the SIP was made): stop, wait for the drives to stop, then a SIP made after that
    c.send(21, 0)
    deadline = time.monotonic() + 10.0
    while world.motor_velocity != (0.0, 0.0):
        assert time.monotonic() < deadline, world.motor_velocity
        c.packets(0.1)
    c.packets(0.15)
    c.port.reset_input_buffer()
    c.buf.clear()
    s = c.sip()
    th1 = world.true_pose.theta
    assert th1 > math.radians(20)
    assert s["rotvel"] == 0
    assert s["th"] * 2 * math.pi / 4096 == pytest.approx(world.odometry().theta, abs=math.radians(0.1))
    assert world.odometry().theta == pytest.approx(th1, abs=math.radians(2))
    c.send(9, -60)  # ROTATE = RVEL
    c.packets(1.0)
    assert world.true_pose.theta < th1 - math.radians(40)
    c.send(21, 0)
    c.packets(0.3)
    # VEL2 L=+10 R=-10 (x 20 mm/s): spin clockwise, wheels at +-200 mm/s
    c.send(32, vel2_arg(10, -10))
    c.packets(0.6)
    th2 = world.true_pose.theta
    s = c.sip()
    assert (s["lvel"], s["rvel"]) == (200, -200)
    c.packets(0.5)
    assert world.true_pose.theta < th2
    # VEL2 with a negative left byte travels as a negative int
    c.send(32, vel2_arg(-5, -5))
    c.packets(0.5)
    assert world.target_velocity[0] == pytest.approx(-0.1)
    assert world.target_velocity[1] == pytest.approx(0.0)


def test_speed_limits_accelerations_stop_and_estop(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(6, 100)  # SETV 100 mm/s caps VEL
    c.send(11, 500)
    c.packets(0.5)
    assert world.target_velocity[0] == pytest.approx(0.1)
    c.send(6, 2200)
    c.send(10, 20)  # SETRV 20 deg/s caps RVEL
    c.send(21, 90)
    c.packets(0.3)
    assert world.target_velocity[1] == pytest.approx(math.radians(20))
    c.send(21, 0)
    c.send(5, 200)  # SETA +200 mm/s²
    c.send(5, -1000)  # SETA -1000: deceleration
    c.packets(0.2)
    assert (world.acc_v, world.dec_v) == (pytest.approx(0.2), pytest.approx(1.0))
    c.send(23, 50)
    c.send(23, -90)
    c.packets(0.2)
    assert (world.acc_w, world.dec_w) == (pytest.approx(math.radians(50)), pytest.approx(math.radians(90)))
    c.send(11, 600)
    c.packets(1.0)
    v1 = world.motor_velocity[0]
    assert 0.1 < v1 < 0.35  # 0.2 m/s² ramp
    c.send(29)  # STOP
    c.packets(0.6)
    assert world.motor_velocity[0] == 0.0
    c.send(5, 2000)
    c.send(11, 500)
    c.packets(0.6)
    assert world.motor_velocity[0] == pytest.approx(0.5)
    t0 = time.monotonic()
    c.send(55)  # E_STOP
    while world.motor_velocity[0] > 0 and time.monotonic() - t0 < 2:
        time.sleep(0.01)
    assert time.monotonic() - t0 < 0.5
    c.packets(0.15)
    assert c.sip()["lvel"] == 0


def test_config_sonar_bumpstall_hostbaud_seto_and_bad_checksums(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(18, 1)  # CONFIG 1
    d = c.wait_for(lambda d: d[0] == 0x20)
    typ, sub, ser = d[1:].split(b"\0")[:3]
    assert (typ, sub) == (b"Pioneer", b"p3dx")
    c.send(28, 1)  # SONAR 1
    s = c.wait_for(lambda d: d[0] in (0x32, 0x33) and parse_sip(d)["sonar"])
    s = parse_sip(s)
    assert s["flags"] & 0x1E == 0x1E and all(r == 5000 for _, r in s["sonar"])
    c.send(50, 4)  # HOSTBAUD 4 = 115200
    c.packets(0.2)
    assert fp.host_baud == 115200
    # bad checksum: VEL 400 with a flipped checksum byte is ignored
    bad = bytearray(pkt(11, 400))
    bad[-1] ^= 0xFF
    c.send(0, raw=bytes(bad))
    c.packets(0.3)
    assert world.target_velocity[0] == 0.0
    assert fp.status()["bad_checksums"] >= 1
    c.send(11, 300)
    c.packets(0.8)
    assert c.sip()["x"] > 0
    c.send(11, 0)
    c.packets(0.4)
    c.send(7)  # SETO: odometry origin reset
    c.packets(0.3)
    s = c.sip()
    assert s["x"] == 0 and s["th"] == 0
    # BUMPSTALL 1: a front bumper hit stalls the drives
    c.send(44, 1)
    c.send(11, 300)
    c.packets(0.5)
    world.bumpers_front = 0b10
    s = parse_sip(c.wait_for(lambda d: d[0] in (0x32, 0x33) and parse_sip(d)["stall"] & 0xFF00))
    assert s["stall"] & 0x0101 == 0x0101 and (s["stall"] >> 9) & 0x7F == 0b10
    c.packets(0.5)
    assert world.motor_velocity == (0.0, 0.0)


@pytest.mark.slow
def test_watchdog_stops_the_drives_and_does_not_resume(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(11, 200)
    t_last = time.monotonic()
    c.packets(1.2)
    assert world.motor_velocity[0] == pytest.approx(0.2)  # still moving 1.2 s after the last packet
    while world.target_velocity[0] != 0.0 and time.monotonic() - t_last < 4:
        time.sleep(0.02)
    waited = time.monotonic() - t_last
    assert 1.5 < waited < 3.0
    assert fp.status()["watchdog_tripped"]
    c.send(0)  # PULSE re-arms; the old velocity does not come back
    c.packets(0.5)
    assert not fp.status()["watchdog_tripped"] and world.target_velocity == (0.0, 0.0)
    # PULSE as a keep-alive holds a velocity beyond 2 s
    c.send(11, 100)
    for _ in range(6):
        c.packets(0.5)
        c.send(0)
    assert world.target_velocity[0] == pytest.approx(0.1)


def test_stop_button_disables_motors_until_enable(fake_pty):
    fp, world, c = fake_pty
    opened(c)
    c.send(11, 300)
    c.packets(0.4)
    fp.set_stop_button(True)
    s = parse_sip(c.wait_for(lambda d: d[0] in (0x32, 0x33) and parse_sip(d)["flags"] & 0x20))
    assert s["flags"] & 1 == 0
    c.send(4, 1)  # refused while pressed
    c.send(11, 300)
    c.packets(0.5)
    assert world.target_velocity[0] == 0.0
    fp.set_stop_button(False)
    c.send(11, 300)
    c.packets(0.3)
    assert world.target_velocity[0] == 0.0  # still disabled
    c.send(4, 1)
    c.send(11, 300)
    c.packets(0.3)
    assert world.target_velocity[0] == pytest.approx(0.3)


def test_tcp_one_client_at_a_time_and_back_to_noconn_when_lost():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakePioneer(world, tcp_port=0, log=lambda m: None) as fp:
        port = fp.tcp_port
        a = socket.create_connection(("127.0.0.1", port))
        ca = Client(a)
        opened(ca)
        ca.send(11, 300)
        ca.packets(0.3)
        assert world.target_velocity[0] == pytest.approx(0.3)
        b = socket.create_connection(("127.0.0.1", port))
        b.settimeout(2.0)
        assert b.recv(10) == b""  # refused: closed at once
        b.close()
        a.close()  # lost client: drives stop, not connected
        t0 = time.monotonic()
        while fp.connected and time.monotonic() - t0 < 2:
            time.sleep(0.02)
        assert not fp.connected and world.target_velocity == (0.0, 0.0)
        a2 = socket.create_connection(("127.0.0.1", port))
        c2 = Client(a2)
        opened(c2, enable=False)
        a2.close()


def test_pty_client_silence_returns_to_noconn(tmp_path):
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakePioneer(world, pty=True, lost_client_timeout=0.8, watchdog=0.5, log=lambda m: None) as fp:
        port = serial.serial_for_url(fp.pty_path, timeout=0.1)
        c = Client(port)
        opened(c)
        time.sleep(1.3)
        assert not fp.connected
        port.reset_input_buffer()
        c.buf.clear()
        c.handshake(junk=b"")
        c.sip()
        assert fp.connected
        port.close()


@settings(max_examples=80)
@given(st.floats(-40, 40), st.floats(-40, 40), st.floats(-math.pi, math.pi), st.floats(-2, 2))
def test_sip_encoding_wraps_positions_at_15_bits(x, y, th, v):
    m = arcos_server.model("p3dx")
    sip = arcos_server.SipFields(moving=True, x=x, y=y, theta=th, v_left=v, v_right=-v)
    d = arcos_server.encode_sip(sip, m)
    s = parse_sip(d)
    for raw, val in ((s["x"], x), (s["y"], y)):
        assert 0 <= raw < 0x8000
        units = round(val * 1000 / 0.485)
        assert raw == units % 0x8000
    assert abs(math.remainder(s["th"] * 2 * math.pi / 4096 - th, 2 * math.pi)) <= math.pi / 4096 + 1e-9
    assert s["lvel"] == round(v * 1000) and s["rvel"] == round(-v * 1000)


@settings(max_examples=100)
@given(st.lists(st.tuples(st.integers(0, 255), st.one_of(st.none(), st.integers(-32767, 32767))), max_size=8),
       st.binary(max_size=12), st.integers(1, 7))
def test_fake_reader_finds_every_packet_behind_junk_in_any_chunking(cmds, junk, chunk):
    stream = junk.replace(b"\xfa", b"") + b"".join(pkt(c, a) for c, a in cmds)
    r = arcos_server.PacketReader()
    got = []
    for i in range(0, len(stream), chunk):
        got += r.feed(stream[i : i + chunk])
    assert [arcos_server.decode_command(g) for g in got] == [arcos_server.Command(c, a) for c, a in cmds]


def test_head_dhead_and_move_position_modes(fake_pty):
    fp, world, c = fake_pty
    opened(c)

    def settled(pred, timeout: float = 10.0) -> bool:
        """Read the robot's packets until ``pred()`` holds with the drives at rest (a loaded machine runs the
        fake's world late: wait for the motion to end, not for a fixed time)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            c.packets(0.1)
            if world.motor_velocity == (0.0, 0.0) and world.target_velocity == (0.0, 0.0) and pred():
                return True
        return False

    def heading_near(target: float) -> bool:
        return abs(world.odometry().theta - target) <= math.radians(1.0)

    c.send(10, 90)  # SETRV 90 deg/s
    c.send(12, 90)  # HEAD 90: absolute heading in the odometry frame
    assert settled(lambda: heading_near(math.pi / 2)), world.odometry()
    c.send(13, -45)  # DHEAD -45
    assert settled(lambda: heading_near(math.pi / 4)), world.odometry()
    x0, y0, _ = world.odometry()
    c.send(8, 300)  # MOVE 300 mm along the current heading
    c.packets(0.3)  # (under way)
    assert settled(lambda: True)
    x1, y1, _ = world.odometry()
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(0.3, abs=0.006)
    c.send(8, 2000)
    c.packets(0.3)
    assert world.target_velocity != (0.0, 0.0)  # moving toward the 2 m
    c.send(11, 0)  # VEL cancels MOVE
    assert settled(lambda: True)
    x2, y2, _ = world.odometry()
    assert math.hypot(x2 - x1, y2 - y1) < 1.0  # stopped long before the 2 m


def test_close_1_and_open_1_before_sync_are_not_sync_packets(fake_pty):
    fp, world, c = fake_pty
    c.send(2, 1)  # ARIA's CLOSE 1 while not connected: no SYNC2 answer
    c.send(1, 1)  # OPEN 1 "to dislodge": not connected by itself
    assert not c.packets(0.4)
    assert not fp.connected
    opened(c, enable=False)


def _stop_in_a_thread(fake, timeout: float = 5.0) -> threading.Thread:
    """Call ``fake.stop()`` from a thread and wait up to ``timeout`` s for it (a hang fails, not blocks)."""
    t = threading.Thread(target=fake.stop, daemon=True)
    t.start()
    t.join(timeout)
    return t


def test_a_client_that_stops_reading_neither_blocks_nor_deafens_the_fake():
    """A SIGSTOPped driver keeps the port open and reads nothing: the pty fills, the fake drops the SIPs
    that do not fit (as a serial port's output buffer overflows), goes on listening and driving, and
    ``stop()`` ends its loop at once."""
    world = DiffDriveWorld(WorldConfig(**FAST))
    fp = FakePioneer(world, pty=True, sip_period=0.002, lost_client_timeout=None, log=lambda m: None)
    fp.start()
    port = serial.serial_for_url(fp.pty_path, baudrate=9600, timeout=0.1)
    try:
        c = Client(port)
        opened(c)
        # from here on the client reads nothing
        deadline = time.monotonic() + 30.0
        while fp.links[0].dropped_tx == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert fp.links[0].dropped_tx > 0, "the pty never filled"
        assert port.in_waiting > 1000  # what the client left unread
        c.send(11, 200)  # VEL 200 mm/s: the fake still hears and obeys
        deadline = time.monotonic() + 5.0
        while world.target_velocity[0] == 0.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert world.target_velocity[0] == pytest.approx(0.2)
        dropped = fp.links[0].dropped_tx
        time.sleep(0.3)
        assert fp.links[0].dropped_tx > dropped  # the loop goes on (and drops what does not fit)
        assert fp.running
    finally:
        t = _stop_in_a_thread(fp)
        port.close()
    assert not t.is_alive(), "stop() blocked"
    assert not fp.running
    assert world.target_velocity == (0.0, 0.0)
