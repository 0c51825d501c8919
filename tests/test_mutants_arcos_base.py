"""robot_driver/arcos_base.py pinned where the mutation check (benchmarks/mutation.py) found single-line
changes no other test caught: the pure helpers (angle wrapping, the 15-bit encoder counters, naming the
protocol a wrong device speaks), then ArcosBase against a scripted Pioneer on a simulated serial line
and clock: handshake and its diagnosis, CONFIG, the baud switch, the first SIP, odometry and sonar,
velocity packets, losing the link, poll, close and estop."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
import serial

from robot_driver.arcos_base import ArcosBase, signed15, sniff_protocol, unwrap15, wrap_angle
from robot_driver.base import BaseDisconnected, BaseError
from robot_driver.clock import Clock
from robot_driver.models import load_base_config
from sim_hw import arcos_server as ac

CFG = load_base_config("pioneer3dx")


def test_wrap_angle_keeps_its_range_and_values_in_it():
    for a in (-3.0, -2.5, -1.0, -0.3, 0.0, 0.3, 0.9, 1.0, 3.0, math.pi):
        assert wrap_angle(a) == pytest.approx(a, abs=1e-12)
        assert wrap_angle(a + 2 * math.pi) == pytest.approx(a, abs=1e-12)
        assert wrap_angle(a - 6 * math.pi) == pytest.approx(a, abs=1e-12)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]


def test_the_15_bit_counters():
    assert [signed15(v) for v in (0, 1, 0x3FFF, 0x4000, 0x7FFC, 0x7FFF, 0x8005)] == [
        0, 1, 0x3FFF, -0x4000, -4, -1, 5]
    assert unwrap15(0x7FFE, 0x0003) == 5  # forward across the wrap
    assert unwrap15(0x0003, 0x7FFE) == -5  # backward across it
    assert unwrap15(100, 100 + 0x3FFF) == 0x3FFF and unwrap15(100, 100 + 0x4000) == -0x4000
    assert unwrap15(0x7000, 0x7000) == 0


def _heartbeat_bytes() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(10, 3, 0, 0, 0).pack(mav)


def test_sniff_protocol_names_mavlink_and_nothing_else():
    hb = _heartbeat_bytes()
    assert sniff_protocol(hb + hb) == "MAVLink"
    assert sniff_protocol(hb) is None  # one frame could be chance in random bytes: two of one sender
    assert sniff_protocol(b"\x00\x17junk" + hb + hb) == "MAVLink"  # found after garbage too
    assert sniff_protocol(b"") is None
    # frames of an unknown message id (no CRC seed to check them): repeated noise, not a MAVLink device
    assert sniff_protocol(b"\xfe\x09" * 20) is None
    assert sniff_protocol(b"\x00\x01\x02 hello, not a protocol \xff" * 3) is None
    assert sniff_protocol(bytes.fromhex("fafb03000000")) is None  # ARCOS is not named here


# ------------------------------------------------------------------ a Pioneer on a simulated line
#
# The driver opens its port through ``serial.serial_for_url``; here that returns :class:`SimLine`, a
# port whose other end is a small scripted Pioneer written from the protocol facts (framing and packet
# layouts from sim_hw.arcos_server, not the driver's codec). Time is a simulated clock that moves only
# when the driver waits on the line or sleeps, so every time below is exact and the machine's load does
# not matter.


class Spin(AssertionError):
    """The driver keeps reading a simulated clock that it never lets move: a hang in a lockstep run."""


class SimClock(Clock):
    simulated = True

    def __init__(self) -> None:
        self.t = 1000.0  # far from 0: a difference of two times is exact, so waits end exactly on time
        self.sleeps: list[float] = []
        self._reads = 0

    def monotonic(self) -> float:
        self._reads += 1
        if self._reads > 20_000:
            raise Spin(f"the driver read the clock {self._reads} times at t={self.t} without waiting")
        return self.t

    def time_ns(self) -> int:
        return round(self.t * 1e9)

    def advance_to(self, t: float) -> None:
        if t > self.t:
            self.t = t
        self._reads = 0

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.advance_to(self.t + seconds)


MODEL = ac.model("p3dx")
RATES = {0: 9600, 1: 19200, 2: 38400, 3: 57600, 4: 115200}  # HOSTBAUD argument -> baud


def config_data(auto_baud: int = 2) -> bytes:
    """DATA of a CONFIG packet (the fake's encoder) with its AUTOBAUD field set to ``auto_baud``."""
    data = ac.encode_config(ac.ConfigValues(serial="SN7"))
    tail = bytes([5, 5, 0, 40, 2])  # FrontBumps, RearBumps, Charger, SonarCycle, AutoBaud
    assert data.count(tail) == 1
    return data.replace(tail, tail[:-1] + bytes([auto_baud]))


class SimLine:
    """The driver's serial port and, at its other end, a Pioneer.

    The robot echoes SYNC0/SYNC1, answers SYNC2 (name "sim", class "Pioneer", ``subclass``), opens on
    OPEN 1 after SYNC2 and then streams a SIP every ``sip_period`` s; it answers CONFIG with
    ``config`` (DATA, None = never), enables its motors on ENABLE 1, follows HOSTBAUD at once, and stops
    streaming ``close_lag`` s after CLOSE (SIPs already on their way still arrive). Bytes sent at
    another rate than the receiver's arrive as junk. ``script(line, command)`` may take a command
    before the robot does (returning True). Everything the driver wrote is in ``wire`` and, as the
    robot read it, in ``got`` (time, port rate, command)."""

    def __init__(self, clock: SimClock, *, subclass: str = "p3dx", sip_period: float = 0.1,
                 config: bytes | None = None, start_open: bool = False, close_lag: float = 0.0,
                 latency: float = 0.005, script=None, refuse_baud: bool = False, baud: int = 9600) -> None:
        self.clock = clock
        self.subclass = subclass
        self.sip_period = sip_period
        self.config = config
        self.close_lag = close_lag
        self.latency = latency
        self.script = script
        self.refuse_baud = refuse_baud
        self._baud = baud
        self.robot_baud = baud
        self.bauds: list[tuple[float, int]] = []  # (time, rate) the driver set the port to
        self.flushes: list[float] = []
        self.wire = bytearray()
        self.got: list[tuple[float, int, ac.Command]] = []
        self.closed = False
        self.reader = ac.PacketReader()
        self.inbox: list[tuple[float, bytes, int]] = []  # (arrival, bytes, rate sent at)
        self.stage = 0
        self.motors = False
        self.sip_moving = False
        self.stream_until: float | None = None
        self.next_sip: float | None = clock.t + sip_period if start_open else None
        self.x = self.y = 0.0
        self.sips: list[bytes] = []  # DATA of the next SIPs to stream, before the robot's own
        self.writes = 0
        self.fail_write: Exception | None = None  # raised by the next write / read
        self.fail_read: Exception | None = None
        self.opened: list[tuple] = []  # the arguments of serial_for_url

    # the port, as the driver uses it
    @property
    def baudrate(self) -> int:
        return self._baud

    @baudrate.setter
    def baudrate(self, value) -> None:
        if not isinstance(value, int):
            raise ValueError(f"Not a valid baudrate: {value!r}")
        if self.refuse_baud and value != self._baud:
            raise serial.SerialException(f"cannot set {value} baud")
        self._baud = value
        self.bauds.append((self.clock.t, value))

    def write(self, data: bytes) -> int:
        if self.fail_write is not None:
            raise self.fail_write
        self.writes += 1
        self.wire += data
        if self._baud == self.robot_baud:
            for pkt in self.reader.feed(bytes(data)):
                cmd = ac.decode_command(pkt)
                self.got.append((self.clock.t, self._baud, cmd))
                if not (self.script and self.script(self, cmd)):
                    self._robot(cmd)
        return len(data)

    def flush(self) -> None:
        self.flushes.append(self.clock.t)

    def close(self) -> None:
        self.closed = True

    def read(self, size: int) -> bytes:
        if self.fail_read is not None:
            raise self.fail_read
        self._stream()
        now = self.clock.t
        out = bytearray()
        while self.inbox and self.inbox[0][0] <= now and len(out) < size:
            _, data, rate = self.inbox.pop(0)
            out += data if rate == self._baud else b"\xff" * len(data)
        return bytes(out)

    def wait_readable(self, timeout: float) -> bool:
        self._stream()
        now = self.clock.t
        due = [t for t, _, _ in self.inbox]
        if self.next_sip is not None:
            due.append(self.next_sip)
        first = min(due, default=math.inf)
        if first <= now:
            return True
        if first <= now + timeout:
            self.clock.advance_to(first)
            self._stream()
            return True
        self.clock.advance_to(now + timeout)
        self._stream()
        return False

    # the robot
    def emit(self, data: bytes, at: float | None = None) -> None:
        """Send DATA (framed here) toward the driver, arriving at ``at`` (default: after the latency)."""
        t = self.clock.t + self.latency if at is None else at
        self.inbox.append((t, ac.frame(data), self.robot_baud))
        self.inbox.sort(key=lambda item: item[0])

    def sip_data(self) -> bytes:
        if self.sips:
            return self.sips.pop(0)
        return ac.encode_sip(ac.SipFields(moving=self.sip_moving, x=self.x, y=self.y, theta=0.0,
                                          v_left=0.0, v_right=0.0, motors_enabled=self.motors), MODEL)

    def _stream(self) -> None:
        while self.next_sip is not None and self.next_sip <= self.clock.t:
            t = self.next_sip
            if self.stream_until is not None and t > self.stream_until:
                self.next_sip = self.stream_until = None
                return
            self.inbox.append((t, ac.frame(self.sip_data()), self.robot_baud))
            self.inbox.sort(key=lambda item: item[0])
            self.next_sip = t + self.sip_period

    def _robot(self, c: ac.Command) -> None:
        self._stream()
        if self.next_sip is None:  # not open
            if c.arg is None and c.cmd in (0, 1):
                self.stage = c.cmd + 1
                self.emit(bytes([c.cmd]))
            elif c.arg is None and c.cmd == 2:
                self.stage = 3
                self.emit(ac.encode_sync2("sim", "Pioneer", self.subclass))
            elif c.cmd == 1 and c.arg == 1 and self.stage == 3:
                self.next_sip = self.clock.t + self.sip_period
            return
        if c.cmd == 2 and c.arg is not None:  # CLOSE
            self.stream_until = self.clock.t + self.close_lag
            self.motors = False
            self.stage = 0
        elif c.cmd == 4:
            self.motors = bool(c.arg)
        elif c.cmd == 18 and self.config is not None:
            self.emit(self.config)
        elif c.cmd == 50:
            self.robot_baud = RATES[c.arg]

    # what the robot read
    def commands(self, cmd: int | None = None) -> list[tuple[float, int, ac.Command]]:
        return [g for g in self.got if cmd is None or g[2].cmd == cmd]

    def names(self) -> list[int]:
        return [c.cmd for _, _, c in self.got]


def sip(x: int = 0, y: int = 0, th: int = 0, lv: int = 0, rv: int = 0, *, battery: int = 125,
        flags: int = 1, sonars: tuple[tuple[int, int], ...] = (), rotvel: int | None = None,
        battery_x10: int = 0) -> bytes:
    """DATA of a SIP written out here: counters in encoder units, velocities in mm/s, sonar (number,
    range units); the extensions (BATTERYX10, CHARGESTATE, ROTVEL 0.1 deg/s) only with ``rotvel``."""
    out = struct.pack("<BHHhhhBHhHB", 0x32, x, y, th, lv, rv, battery, 0, 0, flags, 0)
    out += bytes([len(sonars)]) + b"".join(struct.pack("<BH", n, r) for n, r in sonars)
    out += bytes(5)  # gripper, anport, analog, digin, digout
    if rotvel is not None:
        out += struct.pack("<HBh", battery_x10, 0, rotvel)
    return out


URL = "/dev/ttySIM0"


@pytest.fixture
def rig(monkeypatch):
    """``rig(url=URL, cfg=CFG, line=dict(...), **driver_options) -> (base, line)``: an ArcosBase on a
    :class:`SimLine` and a simulated clock."""

    def make(url: str = URL, cfg=CFG, line: dict | None = None, **kw):
        clock = SimClock()
        sim = SimLine(clock, **(line or {}))

        def serial_for_url(u, baudrate, timeout, write_timeout):
            sim.opened.append((u, baudrate, timeout, write_timeout))
            sim._baud = baudrate
            return sim

        monkeypatch.setattr(serial, "serial_for_url", serial_for_url)
        kw.setdefault("sync_wait", 0.3)
        kw.setdefault("config_wait", 0.5)
        return ArcosBase(url, cfg, clock=clock, **kw), sim

    return make


def test_the_simulated_rig_connects_like_a_pioneer(rig):
    """The rig itself: the whole handshake on the simulated line, in the order ARIA sends it."""
    base, line = rig(line={"config": config_data(auto_baud=0)})
    info = base.connect(timeout=5)
    assert (info.name, info.robot_class, info.subclass) == ("sim", "Pioneer", "p3dx")
    assert "serial=SN7" in info.firmware
    assert line.names()[:4] == [0, 1, 2, 1] and 18 in line.names()
    assert base.status.ready and base.warnings == []
    assert 50 not in line.names() and line.bauds == []  # AUTOBAUD 0: no baud switch
    base.close()
    assert line.closed and line.names()[-4:] == [11, 21, 4, 2]


# ------------------------------------------------------------------ sniff_protocol: broken frames


def test_sniff_protocol_does_not_count_frames_it_could_not_parse():
    """Two corrupted MAVLink frames (pymavlink's BAD_DATA, sender 0/0) are noise, not a protocol."""
    hb = _heartbeat_bytes()
    broken = hb[:-1] + bytes([hb[-1] ^ 0xFF])  # the CRC's last byte flipped
    assert sniff_protocol(broken + broken + broken) is None


# ------------------------------------------------------------------ ArcosBase._diagnose


def test_handshake_failure_with_arcos_packets_lists_their_ids(rig):
    """A robot that answers every SYNC with ARCOS packets of other ids: the error names the port,
    says packets arrived, and lists their ids sorted, once each, as 0xNN."""

    def others(line, cmd):
        line.emit(b"\x10" if len(line.got) % 2 else b"\x05\x01")
        return True

    base, line = rig(line={"script": others})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=1.0)
    msg = str(e.value)
    assert msg.startswith(f"{URL}: ARCOS packets arrived (ids 0x05, 0x10) but the SYNC0/1/2 handshake")
    assert "did not complete in 1.0 s" in msg
    assert line.closed


def test_handshake_failure_on_a_mavlink_device_names_mavlink(rig):
    """A port that streams MAVLink heartbeats and no ARCOS packet: the error says so and which kind
    of base configuration to use."""
    hb = _heartbeat_bytes()

    def mavlink(line, cmd):
        line.inbox.append((line.clock.t + 0.01, hb, line.robot_baud))
        return True

    base, line = rig(line={"script": mavlink})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=1.0)
    assert str(e.value) == (f"{URL} speaks MAVLink, not ARCOS: use a MAVLink base configuration "
                            f"(protocol: mavlink), not pioneer3dx")


def test_mavlink_is_named_from_heartbeats_that_came_in_separate_reads(rig):
    """One heartbeat per SYNC, each read on its own (0.3 s apart): the bytes kept for the diagnosis
    add up over the reads, so two frames of one sender are found and MAVLink named."""
    hb = _heartbeat_bytes()

    def one_per_sync(line, cmd):
        if cmd.arg is None:
            _arrive(line, line.clock.t + 0.01, hb)
        return True

    base, line = rig(line={"script": one_per_sync})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=1.0)
    assert str(e.value).startswith(f"{URL} speaks MAVLink, not ARCOS")


@pytest.mark.parametrize(("junk", "named"), [(4096 - 2 * 21, True), (4096 - 2 * 21 + 1, False)])
def test_the_diagnosis_looks_at_the_first_4096_bytes_only(rig, junk, named):
    """Junk, then two heartbeats (21 bytes each) in a later read: MAVLink is named when both frames
    end within the first 4096 bytes, not when the second ends one byte past them."""
    hb = _heartbeat_bytes()
    assert len(hb) == 21

    def late_frames(line, cmd):
        if len(line.got) == 1:
            _arrive(line, line.clock.t + 0.01, b"\x13\x37" * (junk // 2) + b"\x13" * (junk % 2))
            _arrive(line, line.clock.t + 0.02, hb + hb)
        return True

    base, line = rig(line={"script": late_frames})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=1.0)
    if named:
        assert str(e.value).startswith(f"{URL} speaks MAVLink, not ARCOS")
    else:
        assert str(e.value).startswith(f"{URL} sent {junk + 42} bytes but no valid ARCOS packet")


def test_handshake_failure_on_junk_names_the_baud_rate(rig):
    """Bytes but no valid packet: the error counts them and points at the baud rate."""

    def junk(line, cmd):
        line.inbox.append((line.clock.t + 0.01, b"\x13\x37" * 8, line.robot_baud))
        return True

    base, _ = rig(line={"script": junk})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=1.0)
    msg = str(e.value)
    assert msg.startswith(f"{URL} sent ") and "bytes but no valid ARCOS packet" in msg
    assert "at 9600 baud: wrong baud rate" in msg


# ------------------------------------------------------------------ ArcosBase._handshake / _drain


def test_a_robot_left_open_is_closed_once_and_its_late_sips_drained(rig):
    """A robot still streaming SIPs for an earlier client: CLOSE, then the SIPs still on their way
    (here for 0.15 s) are read and dropped for 0.2 s, so one CLOSE is enough before SYNC0 again."""
    base, line = rig(line={"start_open": True, "close_lag": 0.15})
    base.connect(timeout=5)
    names = line.names()
    assert names[:6] == [0, 2, 0, 1, 2, 1]  # SYNC0, CLOSE 1, SYNC0, SYNC1, SYNC2, OPEN 1
    close_t = line.commands(2)[0][0]
    assert line.got[2][0] - close_t == pytest.approx(0.2, abs=1e-9)  # SYNC0 again after the drain
    base.close()


# ------------------------------------------------------------------ ArcosBase._read_config


def test_config_is_asked_every_200_ms_until_config_wait(rig):
    """No CONFIG answer: the request goes out every 0.2 s (whether SIPs arrive or not) for
    ``config_wait`` s, and the handshake goes on without it."""
    base, line = rig(line={"sip_period": 0.3}, config_wait=0.5)
    info = base.connect(timeout=5)
    asks = [t for t, _, _ in line.commands(18)]
    assert [round(t - asks[0], 9) for t in asks] == [0.0, 0.2, 0.4]
    enable_t = line.commands(4)[0][0]
    assert enable_t - asks[0] == pytest.approx(0.5, abs=1e-9)  # then ENABLE, at the end of config_wait
    assert base.config_packet is None and info.firmware == ""
    base.close()


def test_config_is_asked_at_once_on_a_clock_that_starts_at_zero(rig):
    """A clock whose origin is 0 (a lockstep run's scheduler starts there, so a connect comes within
    its first second): the first CONFIG request still goes out right after OPEN 1, not only once the
    clock reads 1 s, and the robot's answer is read within ``config_wait``."""
    base, line = rig(line={"config": config_data(0)}, config_wait=0.5)
    base.clock.t = 0.0
    info = base.connect(timeout=5)
    (t_open, _, _), = [g for g in line.commands(1) if g[2].arg == 1]
    asks = [t for t, _, _ in line.commands(18)]
    assert t_open < 0.1 and asks == [t_open]  # at once, and once: the answer came
    assert base.config_packet is not None and "serial=SN7" in info.firmware
    base.close()


# ------------------------------------------------------------------ ArcosBase._maybe_switch_baud


def _hostbaud_t(line: SimLine) -> float:
    (t, rate, cmd), = line.commands(50)
    assert rate == 9600 and cmd.arg == 2  # HOSTBAUD 2 (38400), sent at the old rate
    return t


def test_baud_switch_after_autobaud_2(rig):
    """CONFIG says AUTOBAUD 2: HOSTBAUD at 9600, the port switched to 38400 right after it (the
    robot switches at once: its SIPs would be junk meanwhile), PULSE at the new rate, the robot's answer
    keeps it; everything afterwards at 38400."""
    base, line = rig(line={"config": config_data(2)})
    base.connect(timeout=5)
    t_hb = _hostbaud_t(line)
    assert [rate for _, rate in line.bauds] == [38400]
    assert 0 < line.bauds[0][0] - t_hb <= 0.05
    after = [(rate, c) for t, rate, c in line.got if t > t_hb]
    assert after[0] == (38400, ac.Command(0))  # PULSE
    assert {rate for rate, _ in after} == {38400}
    assert [c.cmd for _, c in after][1:3] == [4, 28]  # ENABLE, SONAR: the handshake goes on
    assert base.baudrate == 38400 and base.warnings == []
    assert base.parser.stats.junk_bytes == 0
    assert base.status.ready
    base.close()


def test_baud_switch_goes_back_when_the_robot_does_not_follow(rig):
    """A robot that ignores HOSTBAUD: no packet within 0.9 s at the new rate, so the port goes back to
    the old one with a warning, and the connection carries on at 9600."""

    def deaf(line, cmd):
        return cmd.cmd == 50

    base, line = rig(line={"config": config_data(2), "script": deaf})
    base.connect(timeout=5)
    t_hb = _hostbaud_t(line)
    (t1, r1), (t2, r2) = line.bauds
    assert (r1, r2) == (38400, 9600)
    assert t2 - t1 == pytest.approx(0.9, abs=1e-9)
    assert base.baudrate == 9600
    assert base.warnings == [f"{URL}: no answer at 38400 baud after HOSTBAUD, staying at 9600"]
    assert {rate for t, rate, _ in line.got if t > t_hb} == {9600}
    assert base.status.ready
    base.close()


def test_baud_switch_refused_by_the_port_is_a_warning(rig):
    """The port cannot take the new rate: a warning naming the port, the rate and the error; the
    link stays at 9600 (the robot here ignores HOSTBAUD too)."""
    base, line = rig(line={"config": config_data(2), "script": lambda _, c: c.cmd == 50,
                           "refuse_baud": True})
    base.connect(timeout=5)
    assert base.warnings == [f"{URL}: could not switch to 38400 baud: cannot set 38400 baud"]
    assert base.baudrate == 9600 and line.bauds == []
    assert base.status.ready
    base.close()


def test_no_baud_switch_on_a_socket(rig):
    """socket:// (MobileSim over TCP): no HOSTBAUD whatever CONFIG says."""
    base, line = rig(url="socket://127.0.0.1:8101", line={"config": config_data(2)})
    base.connect(timeout=5)
    assert 50 not in line.names() and line.bauds == [] and base.baudrate == 9600
    base.close()


def test_no_baud_switch_when_already_at_that_rate(rig):
    """Opened at 38400 (``baudrate=``) with switch_to_baud 38400: nothing to switch."""
    base, line = rig(line={"config": config_data(2), "baud": 38400}, baudrate=38400)
    base.connect(timeout=5)
    assert 50 not in line.names() and line.bauds == [] and base.baudrate == 38400
    base.close()


# ------------------------------------------------------------------ ArcosBase._wait_first_sip


def _motors_stay_off(line, cmd):
    return cmd.cmd == 4  # ENABLE has no effect: the robot's STOP button is pressed


def test_motors_left_disabled_are_waited_for_three_sip_timeouts(rig):
    """ENABLE 1 without effect (STOP pressed): the handshake waits max(3 sip_timeout, enable_wait) =
    1.8 s for a SIP with the motors on, then connects with a not-ready status."""
    base, line = rig(line={"script": _motors_stay_off, "config": config_data(0)})  # SIPs off the 1.8 s
    base.connect(timeout=5)
    t_enable = line.commands(4)[0][0]
    assert base.clock.t - t_enable == pytest.approx(1.8, abs=1e-9)
    st = base.status
    assert st.connected and not st.ready and "motors disabled" in st.faults
    base.close()


def test_motors_left_disabled_are_warned_about(rig):
    """The same robot: connect() warns that the motors are still disabled after ENABLE 1 (the wait
    returned from inside its loop at its end once any SIP had come, so the warning was never given)."""
    base, _ = rig(line={"script": _motors_stay_off})
    base.connect(timeout=5)
    base.close()
    assert base.warnings == [f"{URL}: motors still disabled after ENABLE 1 (robot STOP button pressed, "
                             f"or MOTORS switch off)"]


def test_no_sip_after_open_is_an_error_after_three_sip_timeouts(rig):
    """A robot that never starts streaming after OPEN: BaseError naming the port, raised 1.8 s after
    the handshake's last command, and the port closed."""

    def never_open(line, cmd):
        return cmd.cmd == 1 and cmd.arg == 1

    base, line = rig(line={"script": never_open})
    with pytest.raises(BaseError) as e:
        base.connect(timeout=5)
    assert str(e.value) == f"{URL}: handshake done (SYNC0-2, OPEN) but no SIP arrived: not streaming"
    # the error 1.8 s after ENABLE 1, then what close() sends an OPENed robot: stop, ENABLE 0, CLOSE
    t_enable = next(t for t, _, c in line.got if c.cmd == 4 and c.arg == 1)
    closing = [(t, c) for t, _, c in line.got if t > t_enable]
    assert [(c.cmd, c.arg) for _, c in closing][-2] == (4, 0) and closing[-1][1].cmd == 2
    assert closing[0][0] - t_enable == pytest.approx(1.8, abs=1e-9)
    assert line.closed


def test_a_failed_connect_leaves_the_base_disconnected(rig):
    """The same robot: after the failed connect() the base says disconnected and its port is closed (the
    flag stayed set after a failure past OPEN), and the OPENed robot was CLOSEd."""
    base, line = rig(line={"script": lambda _, c: c.cmd == 1 and c.arg == 1})
    with pytest.raises(BaseError):
        base.connect(timeout=5)
    assert line.closed
    assert base.connected is False and base.status.connected is False
    assert line.got[-1][2].cmd == 2  # CLOSE


# ------------------------------------------------------------------ losing the link, poll, close, estop


def _lose_sips(base: ArcosBase, line: SimLine) -> BaseDisconnected:
    line.next_sip = None  # the robot stops streaming
    with pytest.raises(BaseDisconnected) as e:
        for _ in range(50):
            base.poll(0.1)
    return e.value


def test_a_lost_link_stays_lost_with_its_reason(rig):
    """After the SIPs stop: disconnected, the reason named in the status faults and raised again, word
    for word, by every later poll, which writes nothing more; close() then only closes the port."""
    base, line = rig()
    base.connect(timeout=5)
    reason = str(_lose_sips(base, line))
    assert reason.startswith(f"{URL}: no SIP for ") and "(limit 0.6 s)" in reason
    assert base.connected is False
    st = base.status
    assert st.connected is False and reason in st.faults and not st.ready
    n = len(line.wire)
    for _ in range(2):
        with pytest.raises(BaseDisconnected) as e:
            base.poll(0.1)
        assert str(e.value) == reason
    base.close()
    assert len(line.wire) == n and line.closed
    assert base.connected is False


def test_poll_before_connect_names_the_port():
    """poll() on a base never connected: BaseDisconnected "<url>: not connected"."""
    with pytest.raises(BaseDisconnected) as e:
        ArcosBase(URL, CFG).poll()
    assert str(e.value) == f"{URL}: not connected"


def test_poll_waits_only_as_asked(rig):
    """poll() (timeout 0) does not wait and reports no SIP when none is there; poll(0.5) waits for the
    next SIP (0.1 s away) and reports it."""
    base, line = rig()
    base.connect(timeout=5)
    t0 = base.clock.t
    assert base.poll() is False
    assert base.clock.t == t0
    assert base.poll(0.5) is True
    assert base.clock.t - t0 <= 0.1 + 1e-9
    base.close()


def _arrive(line: SimLine, t: float, raw: bytes) -> None:
    """Raw bytes from the robot arriving at ``t``."""
    line.inbox.append((t, raw, line.robot_baud))
    line.inbox.sort(key=lambda item: item[0])


def _sips_by_hand(base: ArcosBase, line: SimLine, t: float) -> None:
    """The robot's own stream stopped and the clock moved to ``t`` (a time exact in binary, as every
    time handed out here is), where one SIP is read: from then on a SIP comes only when a test emits
    one, so the ages poll() compares are exact (the robot stays open: it does not echo a PULSE)."""
    line.next_sip = math.inf
    line.inbox.clear()
    base.clock.advance_to(t)
    line.emit(sip(), at=t)
    assert base.poll() is True and base.clock.t == t


_STOP_ON_THE_WIRE = bytes.fromhex("fafb060b3b00000b3b" "fafb06153b0000153b")  # VEL 0, RVEL 0


def test_the_link_is_lost_only_past_sip_timeout_with_the_age_and_a_stop(rig):
    """sip_timeout 0.5 s: a poll exactly 0.5 s after the last SIP keeps the link; the next one, at
    0.75 s, loses it with "no SIP for 0.75 s (limit 0.5 s)", after writing VEL 0 + RVEL 0 (and nothing
    else, no PULSE) so that a robot whose SIPs are lost but still hears us stops."""
    cfg = dataclasses.replace(CFG, arcos=dataclasses.replace(CFG.arcos, sip_timeout=0.5))
    base, line = rig(cfg=cfg)
    base.connect(timeout=5)
    base.send_velocity(0.3, 0.2)  # moving when the SIPs stop
    _sips_by_hand(base, line, 1100.0)
    assert base.poll(0.5) is False and base.clock.t == 1100.5
    assert base.connected and base.status.faults == ()
    n, k = len(line.wire), len(line.got)
    with pytest.raises(BaseDisconnected) as e:
        base.poll(0.25)
    assert base.clock.t == 1100.75
    assert str(e.value) == f"{URL}: no SIP for 0.75 s (limit 0.5 s)"
    assert bytes(line.wire[n:]) == _STOP_ON_THE_WIRE
    assert line.got[k:] == [(1100.75, 9600, ac.Command(11, 0)), (1100.75, 9600, ac.Command(21, 0))]
    assert base.last_command == (0, 0)
    assert base.connected is False and str(e.value) in base.status.faults


def test_poll_sends_a_pulse_once_keepalive_has_passed_since_the_last_write(rig):
    """keepalive 0.5 s: a poll within 0.5 s of the driver's last write writes nothing; the first poll
    0.5 s after it (exactly) writes one PULSE, and the count starts again from that PULSE; a command
    counts as a write too."""
    base, line = rig()
    base.connect(timeout=5)
    _sips_by_hand(base, line, 1100.0)  # long after the handshake's last write: a PULSE at once
    assert line.got[-1] == (1100.0, 9600, ac.Command(0))
    for t in (1100.25, 1100.5, 1100.75, 1101.0, 1101.125, 1101.5, 1101.625):
        line.emit(sip(), at=t)
    k = len(line.got)
    assert base.poll(1.0) is True and base.clock.t == 1100.25
    assert line.got[k:] == []
    assert base.poll(1.0) is True and base.clock.t == 1100.5
    assert line.got[k:] == [(1100.5, 9600, ac.Command(0))]
    assert base.poll(1.0) is True and base.poll(1.0) is True and base.clock.t == 1101.0
    assert line.got[k:] == [(1100.5, 9600, ac.Command(0)), (1101.0, 9600, ac.Command(0))]
    assert base.poll(1.0) is True and base.clock.t == 1101.125
    base.send_velocity(0.1, 0.0)
    k = len(line.got)
    assert base.poll(1.0) is True and base.clock.t == 1101.5
    assert line.got[k:] == []  # 0.375 s after the command
    assert base.poll(1.0) is True and base.clock.t == 1101.625
    assert line.got[k:] == [(1101.625, 9600, ac.Command(0))]
    base.close()


def test_poll_without_a_timeout_does_not_ask_the_port_to_wait(rig):
    """poll() (timeout 0) reads what has arrived without calling the port's wait_readable at all (on a
    lockstep line even a zero wait runs the scheduler's other events inside the driver's poll);
    poll(0.25) waits through it, never with a zero or negative timeout."""
    base, line = rig()
    base.connect(timeout=5)
    _sips_by_hand(base, line, 1100.0)
    waits: list[float] = []
    wait = line.wait_readable

    def recorded(timeout: float) -> bool:
        waits.append(timeout)
        return wait(timeout)

    line.wait_readable = recorded
    line.emit(sip(), at=1100.0)
    assert base.poll() is True and base.poll() is False and waits == []
    line.emit(sip(), at=1100.25)
    assert base.poll(0.25) is True and base.clock.t == 1100.25
    assert waits and min(waits) > 0
    base.close()


def test_close_stops_disables_then_closes(rig):
    """close(): VEL 0, RVEL 0, ENABLE 0, flushed, a short pause, CLOSE 1, flushed, port closed; the
    base then says disconnected."""
    base, line = rig()
    base.connect(timeout=5)
    n = len(line.got)
    base.close()
    tail = line.got[n:]
    assert [c for _, _, c in tail] == [ac.Command(11, 0), ac.Command(21, 0), ac.Command(4, 0),
                                       ac.Command(2, 1)]
    assert 0 < tail[3][0] - tail[2][0] <= 0.2
    assert len(line.flushes) == 2 and line.closed
    assert base.connected is False and base.status.connected is False


def test_estop_sends_e_stop_and_records_zero(rig):
    """estop(): E_STOP on the wire, and the last command recorded as (0, 0)."""
    base, line = rig()
    base.connect(timeout=5)
    base.send_velocity(0.3, 0.2)
    assert base.last_command == (300, 11)
    base.estop()
    assert line.got[-1][2] == ac.Command(55)
    assert base.last_command == (0, 0)
    base.close()


# ------------------------------------------------------------------ ArcosBase._on_sip


def _next_sip(base: ArcosBase) -> None:
    assert base.poll(0.5) is True


def test_odometry_from_sips_in_si_units(rig):
    """The first SIP's counters are read signed (0x7FFC = -4 units); later ones unwrap across the
    15-bit roll-over; theta, v and w from the model's factors (w from ROTVEL when the SIP carries it, else
    from the wheel speeds); each odometry stamped when its SIP arrived."""
    base, line = rig(line={"config": config_data(0)})
    dist = CFG.arcos.dist_conv_factor
    line.sips = [sip(0x7FFC, 5)]
    base.connect(timeout=5)
    odo = base.odometry
    assert (odo.x, odo.y) == pytest.approx((-4 * dist / 1000, 5 * dist / 1000), abs=1e-12)
    line.sips = [sip(0x0003, 0x7FFE, 1024, 100, 300),
                 sip(0x0010, 0x7FF0, -2048, -50, 50, rotvel=150, battery_x10=131)]
    _next_sip(base)
    odo = base.odometry
    assert odo.stamp_ns == base.clock.time_ns()
    assert (odo.x, odo.y) == pytest.approx((3 * dist / 1000, -2 * dist / 1000), abs=1e-12)
    acf = CFG.arcos.angle_conv_factor
    assert odo.theta == pytest.approx(1024 * acf, abs=1e-12)
    assert odo.v == pytest.approx(0.2, abs=1e-12)
    assert odo.w == pytest.approx((300 - 100) / 2 * CFG.arcos.diff_conv_factor, abs=1e-12)
    n = base.stats["sips"]
    _next_sip(base)
    odo = base.odometry
    assert base.stats["sips"] == n + 1
    assert (odo.x, odo.y) == pytest.approx((0x10 * dist / 1000, -0x10 * dist / 1000), abs=1e-12)
    assert odo.theta == pytest.approx(2 * math.pi - 2048 * acf, abs=1e-12)  # wrapped into (-pi, pi]
    assert odo.v == pytest.approx(0.0, abs=1e-12) and odo.w == pytest.approx(math.radians(15), abs=1e-12)
    assert base.status.battery_v == pytest.approx(13.1)
    base.close()


def test_sonar_readings_become_ranges_by_configured_index(rig):
    """Each (sonar number, range) of a SIP: a RangeReading at the configured index, in m, stamped at
    the SIP; a number the configuration lacks is counted as a sensor error; only the newest 256 are
    kept while nobody takes them."""
    sensors = dataclasses.replace(CFG.sensors, sonar_index={2: 0, 7: 1})
    cfg = dataclasses.replace(CFG, sensors=sensors)
    base, line = rig(cfg=cfg)
    base.connect(timeout=5)
    base.take_ranges()
    errors = base.sensor_errors
    line.sips = [sip(sonars=((7, 1500), (2, 250), (9, 100)))]
    _next_sip(base)
    mono, ns = base.clock.t, base.clock.time_ns()
    got = base.take_ranges()
    assert [(r.sensor, r.range, r.mono, r.stamp_ns) for r in got] == [
        (1, pytest.approx(1.5), mono, ns), (0, pytest.approx(0.25), mono, ns)]
    assert base.sensor_errors == errors + 1 and base.stats["sonar_readings"] == 2
    assert base.take_ranges() == []
    line.sips = [sip(sonars=tuple((2, 10 * k + j) for j in range(40))) for k in range(8)]
    for _ in range(8):
        _next_sip(base)
    got = base.take_ranges()
    assert len(got) == 256 and got[-1].range == pytest.approx((10 * 7 + 39) / 1000)
    assert base.stats["sonar_readings"] == 2 + 320
    base.close()


def test_odometry_adds_up_steps_past_half_the_counter_range(rig):
    """Counters 0x3000, 0x5000, 0x7000: each step (+0x2000) is unwrapped and added, so x reaches
    0x7000 units, not the value read signed (-0x1000)."""
    dist = CFG.arcos.dist_conv_factor
    base, line = rig(line={"config": config_data(0)})
    line.sips = [sip(0x3000, 0x3000)]
    base.connect(timeout=5)
    line.sips = [sip(0x5000, 0x3000), sip(0x7000, 0x1000)]
    _next_sip(base)
    _next_sip(base)
    odo = base.odometry
    assert (odo.x, odo.y) == pytest.approx((0x7000 * dist / 1000, 0x1000 * dist / 1000), abs=1e-12)
    base.close()


def test_velocities_and_ranges_use_the_models_factors(rig):
    """VelConvFactor 2 (mm/s per unit) and RangeConvFactor 2 (mm per unit): wheel speeds 100 and 300
    units are 0.2 and 0.6 m/s; a sonar range of 250 units is 0.5 m."""
    arcos = dataclasses.replace(CFG.arcos, vel_conv_factor=2.0, range_conv_factor=2.0)
    sensors = dataclasses.replace(CFG.sensors, sonar_index={2: 0})
    base, line = rig(cfg=dataclasses.replace(CFG, arcos=arcos, sensors=sensors))
    base.connect(timeout=5)
    base.take_ranges()
    line.sips = [sip(lv=100, rv=300, sonars=((2, 250),))]
    _next_sip(base)
    odo = base.odometry
    assert odo.v == pytest.approx(0.4, abs=1e-12)
    assert odo.w == pytest.approx((600 - 200) / 2 * CFG.arcos.diff_conv_factor, abs=1e-12)
    assert [r.range for r in base.take_ranges()] == [pytest.approx(0.5)]
    base.close()


def test_unknown_sonar_numbers_are_each_counted_and_do_not_hide_the_rest(rig):
    """Two sonar numbers the configuration lacks, before a known one: two sensor errors, and the
    known one's reading still kept."""
    sensors = dataclasses.replace(CFG.sensors, sonar_index={2: 0})
    base, line = rig(cfg=dataclasses.replace(CFG, sensors=sensors))
    base.connect(timeout=5)
    base.take_ranges()
    errors = base.sensor_errors
    line.sips = [sip(sonars=((9, 100), (11, 100), (2, 400)))]
    _next_sip(base)
    assert base.sensor_errors == errors + 2
    assert [(r.sensor, r.range) for r in base.take_ranges()] == [(0, pytest.approx(0.4))]
    base.close()


def test_sips_are_counted_from_zero(rig):
    """stats["sips"]: every SIP read, from the first; no sensor error on a clean link."""
    base, line = rig()
    base.connect(timeout=5)
    n = base.stats["sips"]
    assert n >= 1 and base.sensor_errors == 0
    _sips_by_hand(base, line, 1100.0)
    assert base.stats["sips"] == n + 1
    base.close()


# ------------------------------------------------------------------ ArcosBase._handle


def test_a_sip_that_cannot_be_decoded_is_counted_and_is_no_sip(rig):
    """A SIP too short to decode: one bad_length and one sensor error each (its sonar readings are
    lost), poll() reports no SIP, and the odometry and SIP count stay as they were."""
    base, line = rig()
    base.connect(timeout=5)
    _sips_by_hand(base, line, 1100.0)
    bad, errors, sips, odo = base.stats["bad_length"], base.sensor_errors, base.stats["sips"], base.odometry
    line.emit(sip(x=500)[:10], at=1100.25)
    assert base.poll(0.25) is False and base.clock.t == 1100.25
    assert base.stats["bad_length"] == bad + 1 and base.sensor_errors == errors + 1
    line.emit(sip(x=500)[:10], at=1100.5)
    assert base.poll(0.25) is False and base.clock.t == 1100.5
    assert base.stats["bad_length"] == bad + 2 and base.sensor_errors == errors + 2
    assert base.stats["sips"] == sips and base.odometry is odo
    base.close()


def test_packets_that_are_not_sips_do_not_end_a_poll(rig):
    """A late CONFIG answer and a packet of an id the driver does not know, with no SIP: poll(0.25)
    waits its whole timeout and reports no SIP (its caller would take the odometry as new); the CONFIG
    is kept, the odometry and SIP count stay as they were."""
    base, line = rig()
    base.connect(timeout=5)
    _sips_by_hand(base, line, 1100.0)
    sips, odo = base.stats["sips"], base.odometry
    line.emit(config_data(auto_baud=0), at=1100.125)
    line.emit(b"\x90\x01\x02", at=1100.125)
    assert base.poll(0.25) is False and base.clock.t == 1100.25
    assert base.config_packet is not None and base.config_packet["serial"] == "SN7"
    line.emit(b"\x90\x01\x02", at=1100.375)
    assert base.poll() is False and base.clock.t == 1100.25
    assert base.poll(0.25) is False and base.clock.t == 1100.5
    assert base.stats["sips"] == sips and base.odometry is odo
    base.close()


def test_a_garbled_config_packet_is_a_warning(rig):
    """A CONFIG answer whose strings cannot be read: a warning naming the port and the fault, no
    CONFIG, and the handshake goes on."""
    base, _ = rig(line={"config": b"\x20abc"})
    info = base.connect(timeout=5)
    assert base.warnings[0] == f"{URL}: CONFIG packet: CONFIG packet ends inside string field 'robot_type'"
    assert base.config_packet is None and info.firmware == "" and base.status.ready
    base.close()


# ------------------------------------------------------------------ ArcosBase._open_port, _write, _read


def test_the_port_is_opened_non_blocking_with_the_rate_and_write_timeout(rig):
    """serial_for_url(url, baudrate=..., timeout=0 (reads never block: the driver waits itself),
    write_timeout=...)."""
    base, line = rig(baudrate=19200, write_timeout=0.25, line={"baud": 19200})
    base.connect(timeout=5)
    assert line.opened == [(URL, 19200, 0, 0.25)]
    base.close()
    base, line = rig()
    base.connect(timeout=5)
    assert line.opened == [(URL, 9600, 0, 0.5)]
    base.close()


def test_a_socket_url_is_opened_with_nagle_off():
    """socket:// (MobileSim over TCP): the driver's TCP socket has TCP_NODELAY set, so each small
    command goes out at once (pyserial leaves Nagle on)."""
    import socket

    with socket.create_server(("127.0.0.1", 0)) as server:
        base = ArcosBase(f"socket://127.0.0.1:{server.getsockname()[1]}", CFG)
        base._open_port()
        try:
            sock = base._ser._socket
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        finally:
            base.close()


def test_writing_before_connect_names_the_port():
    """A command on a base never connected: BaseDisconnected "<url>: port is not open"."""
    with pytest.raises(BaseDisconnected) as e:
        ArcosBase(URL, CFG).send_velocity(0.1, 0.0)
    assert str(e.value) == f"{URL}: port is not open"


def test_a_partial_packet_is_kept_until_no_byte_came_for_the_expiry_time(rig, monkeypatch):
    """Expiry 0.125 s: the first bytes of a SIP are held through empty reads until 0.125 s after
    they came (exactly: still held), so the rest completes the SIP; a partial packet held longer is
    dropped (one bad_length) and the next SIP is read whole."""
    import robot_driver.arcos_base as arcos_base

    monkeypatch.setattr(arcos_base, "_PKT_EXPIRE_S", 0.125)
    dist = CFG.arcos.dist_conv_factor
    base, line = rig()
    base.connect(timeout=5)
    _sips_by_hand(base, line, 1100.0)
    frame = ac.frame(sip(x=7))
    _arrive(line, 1100.0, frame[:8])
    assert base.poll() is False and base.poll() is False  # the second read is empty
    base.clock.advance_to(1100.125)
    assert base.poll() is False
    _arrive(line, 1100.125, frame[8:])
    assert base.poll() is True and base.odometry.x == pytest.approx(7 * dist / 1000, abs=1e-12)
    bad = base.stats["bad_length"]
    _arrive(line, 1100.25, ac.frame(sip(x=9))[:8])
    base.clock.advance_to(1100.25)
    assert base.poll() is False
    base.clock.advance_to(1100.5)
    assert base.poll() is False and base.stats["bad_length"] == bad + 1
    line.emit(sip(x=11), at=1100.5)
    assert base.poll() is True and base.odometry.x == pytest.approx(11 * dist / 1000, abs=1e-12)
    base.close()


def test_bytes_and_packets_out_are_counted(rig):
    """stats: bytes_out is every byte written, packets_out every write (VEL + RVEL go in one)."""
    base, line = rig()
    base.connect(timeout=5)
    n = line.writes
    base.send_velocity(0.1, 0.0)
    assert base.stats["bytes_out"] == len(line.wire) and base.stats["packets_out"] == n + 1 == line.writes
    base.close()


@pytest.mark.parametrize(("error", "says"), [
    (serial.SerialTimeoutException("Write timeout"), "write timed out after 0.5 s"),
    (serial.SerialException("device reports readiness to write but wrote nothing"),
     "write failed: device reports readiness to write but wrote nothing"),
    (OSError(5, "Input/output error"), "write failed: [Errno 5] Input/output error"),
])
def test_a_failed_write_loses_the_link_naming_the_port_and_why(rig, error, says):
    """A write that times out or fails: BaseDisconnected "<url>: <why>", disconnected, the reason in
    the status faults."""
    base, line = rig()
    base.connect(timeout=5)
    line.fail_write = error
    with pytest.raises(BaseDisconnected) as e:
        base.send_velocity(0.1, 0.0)
    assert str(e.value) == f"{URL}: {says}"
    assert base.connected is False and str(e.value) in base.status.faults
    base.close()


def test_a_failed_read_loses_the_link_naming_the_port_and_why(rig):
    """A read that fails (device unplugged): BaseDisconnected naming the port and the error."""
    base, line = rig()
    base.connect(timeout=5)
    line.fail_read = OSError(5, "Input/output error")
    with pytest.raises(BaseDisconnected) as e:
        base.poll(0.2)
    assert str(e.value) == (f"{URL}: read failed ([Errno 5] Input/output error): port closed or device "
                            f"unplugged")
    assert base.connected is False
    base.close()


# ------------------------------------------------------------------ ArcosBase.velocity_packets


def _commands(data: bytes) -> list[ac.Command]:
    return [ac.decode_command(d) for d in ac.PacketReader().feed(data)]


def test_vel_rvel_quantised_and_capped():
    """VEL mm/s and RVEL deg/s, rounded, capped at the firmware's absolute maxima (2.2 m/s, 500
    deg/s) both ways; last_command follows."""
    base = ArcosBase(URL, CFG)
    for (u1, u2), (mm, deg) in [((0.1234, math.radians(20.4)), (123, 20)), ((-0.3, -0.5), (-300, -29)),
                                ((5.0, 20.0), (2200, 500)), ((-5.0, -20.0), (-2200, -500)),
                                ((0.0, 0.0), (0, 0))]:
        assert _commands(base.velocity_packets(u1, u2)) == [ac.Command(11, mm), ac.Command(21, deg)]
        assert base.last_command == (mm, deg)


def test_vel2_wheel_speeds_quantised_and_clamped_to_a_byte():
    """VEL2: left/right = (v ∓ w / DiffConvFactor) / Vel2Divisor, rounded, in -128..127 (high byte
    left); the inputs capped first; each wheel clamped at both ends; 1.689 m/s is 84.45 units."""
    cfg = dataclasses.replace(CFG, arcos=dataclasses.replace(CFG.arcos, velocity_command="vel2"))
    base = ArcosBase(URL, cfg)
    for (u1, u2), wheels in [((0.2, 0.0), (10, 10)), ((0.0, -0.112), (1, -1)), ((3.0, 0.0), (110, 110)),
                             ((0.0, 8.0), (-71, 71)), ((0.0, 20.0), (-78, 78)), ((2.2, 8.0), (39, 127)),
                             ((-2.2, 8.0), (-128, -39)), ((2.2, -8.0), (127, 39)),
                             ((-2.2, -8.0), (-39, -128)), ((1.689, 0.0), (84, 84))]:
        (cmd,) = _commands(base.velocity_packets(u1, u2))
        assert cmd.cmd == 32 and ac.vel2_wheels(cmd.arg) == wheels, (u1, u2)
        assert base.last_command == wheels


@pytest.mark.parametrize(("u1", "u2"), [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 0.1)])
def test_a_non_finite_command_is_refused(u1, u2):
    """NaN or infinity: BaseError naming both values, nothing recorded."""
    base = ArcosBase(URL, CFG)
    with pytest.raises(BaseError) as e:
        base.velocity_packets(u1, u2)
    assert str(e.value) == f"velocity command must be finite, got u1={u1}, u2={u2}"
    assert base.last_command is None


# ------------------------------------------------------------------ ArcosBase.__init__


def test_a_configuration_of_another_protocol_is_refused():
    """A base configuration without an ``arcos`` section: BaseError naming its file and protocol."""
    ardu = load_base_config("ardurover")
    with pytest.raises(BaseError) as e:
        ArcosBase(URL, ardu)
    assert str(e.value) == f"{ardu.path}: protocol is 'mavlink', not 'arcos'"


def test_before_connect_nothing_is_known(rig):
    """A new base: no info, no CONFIG, no warnings, no odometry, no ranges, nothing counted, not
    connected."""
    base, _ = rig()
    assert base.info is None and base.config_packet is None and base.warnings == []
    assert base.odometry is None and base.take_ranges() == [] and base.sensor_errors == 0
    assert base.connected is False and base.status.connected is False and base.status.faults == ()
    assert base.stats["sips"] == 0 and base.stats["connects"] == 0


def test_a_configuration_without_sensors_connects_without_sonar(rig):
    """No sensors section (``sensors: None``): the base is built, connects without SONAR, and the
    sonar readings of its SIPs are ignored, not counted as errors."""
    base, line = rig(cfg=dataclasses.replace(CFG, sensors=None), line={"config": config_data(0)})
    base.connect(timeout=5)
    assert 28 not in line.names()
    line.sips = [sip(sonars=((2, 250), (9, 100)))]
    _next_sip(base)
    assert base.take_ranges() == [] and base.sensor_errors == 0 and base.stats["sonar_readings"] == 0
    base.close()


def test_default_timing_is_arias(rig):
    """Defaults (ARIA 1.0): each SYNC waits 1.0 s for its echo, CONFIG is asked for during 1.0 s,
    writes time out after 0.5 s."""
    base, line = rig(line={"script": lambda _, c: True})  # a silent robot
    base = ArcosBase(URL, CFG, clock=base.clock)
    with pytest.raises(BaseError, match="no answer from"):
        base.connect(timeout=3.5)
    syncs = [t for t, _, c in line.got if c == ac.Command(0)]
    assert [round(b - a, 9) for a, b in zip(syncs, syncs[1:], strict=False)] == [1.0, 1.0, 1.0]
    assert line.opened[-1] == (URL, 9600, 0, 0.5)
    base, line = rig()
    base = ArcosBase(URL, CFG, clock=base.clock)
    base.connect(timeout=5)
    asks = [t for t, _, _ in line.commands(18)]
    assert line.commands(4)[0][0] - asks[0] == pytest.approx(1.0, abs=1e-9)
    base.close()


# ------------------------------------------------------------------ ArcosBase._handshake


def test_silence_gets_close_after_two_tries_and_open_after_three(rig):
    """A silent port (ARIA): SYNC0, SYNC0, CLOSE 1, SYNC0, OPEN 1 "to dislodge", then the count starts
    over; at the deadline the error names the port, the time and the SYNC packets sent."""
    base, line = rig(line={"script": lambda _, c: True}, sync_wait=1.0)
    with pytest.raises(BaseError) as e:
        base.connect(timeout=4.5)
    assert [c for _, _, c in line.got] == [ac.Command(0), ac.Command(0), ac.Command(2, 1), ac.Command(0),
                                           ac.Command(1, 1), ac.Command(0), ac.Command(0), ac.Command(2, 1)]
    assert str(e.value) == (f"no answer from {URL} in 4.5 s (5 SYNC packets sent): is the robot switched "
                            f"on, the cable plugged in and the port right?")


def test_an_answer_starts_the_silence_count_over(rig):
    """A robot that echoes the first SYNC0 and then falls silent: SYNC1 unanswered is the first
    silent try (SYNC0 again), SYNC0 unanswered the second (CLOSE 1), not CLOSE right after SYNC1."""

    def once(line, cmd):
        if len(line.got) == 1:
            line.emit(b"\x00")
        return True

    base, line = rig(line={"script": once}, sync_wait=1.0)
    with pytest.raises(BaseError):
        base.connect(timeout=3.5)
    assert [c for _, _, c in line.got][:5] == [ac.Command(0), ac.Command(1), ac.Command(0),
                                               ac.Command(2, 1), ac.Command(0)]


def test_a_reply_with_another_id_restarts_at_sync0(rig):
    """SYNC1 answered once with a packet of id 0x05 (not a SIP): the next try is SYNC0, not SYNC1."""

    def odd_reply(line, cmd):
        if cmd == ac.Command(1) and not line.commands(1)[:-1]:
            line.emit(b"\x05")
            return True
        return False

    base, line = rig(line={"script": odd_reply, "config": config_data(0)})
    base.connect(timeout=5)
    assert line.names()[:6] == [0, 1, 0, 1, 2, 1]
    base.close()


def test_connect_gives_up_after_10_s_by_default(rig):
    """connect() with no timeout: a silent robot is given 10 s."""
    base, _ = rig(line={"script": lambda _, c: True}, sync_wait=1.0)
    with pytest.raises(BaseError) as e:
        base.connect()
    assert str(e.value).startswith(f"no answer from {URL} in 10.0 s (10 SYNC packets sent)")


def test_each_connect_is_counted_and_its_info_kept(rig):
    """Two connects: stats["connects"] 2, and base.info is what the last connect() returned."""
    base, _ = rig(line={"config": config_data(0)})
    for n in (1, 2):
        info = base.connect(timeout=5)
        assert base.info is info and base.stats["connects"] == n
        base.close()


def test_firmware_limits_are_capped_at_the_largest_argument(rig):
    """Limits beyond what a 16-bit argument holds (40 m/s, 40 000 deg/s): SETV and SETRV 32767."""
    limits = dataclasses.replace(CFG.limits, max_v=40.0, max_w=math.radians(40000))
    base, line = rig(cfg=dataclasses.replace(CFG, limits=limits), line={"config": config_data(0)})
    base.connect(timeout=5)
    assert [c for _, _, c in line.got if c.cmd in (6, 10)] == [ac.Command(6, 32767), ac.Command(10, 32767)]
    base.close()


def test_after_sync2_open_config_enable_sonar_limits_and_zero(rig):
    """After SYNC2: OPEN 1, CONFIG, ENABLE 1, SONAR 1, SETV/SETRV from the limits (rounded up: 750 mm/s,
    100 deg/s), VEL 0, RVEL 0; the firmware string from CONFIG."""
    base, line = rig(line={"config": config_data(0)})
    info = base.connect(timeout=5)
    cmds = [c for _, _, c in line.got]
    assert cmds[3:] == [ac.Command(1, 1), ac.Command(18, 1), ac.Command(4, 1), ac.Command(28, 1),
                        ac.Command(6, 750), ac.Command(10, 100), ac.Command(11, 0), ac.Command(21, 0)]
    assert info.firmware == "robot_type=Pioneer subtype=p3dx serial=SN7 firmware_version=omniservo-sim 1.0"
    assert info.protocol == "arcos" and base.connects == 1 and base.stats["connects"] == 1
    base.close()


def test_no_sonar_and_no_limits_when_not_configured(rig):
    """No sonar ring in the configuration: no SONAR; set_firmware_limits false: no SETV/SETRV."""
    cfg = dataclasses.replace(CFG, arcos=dataclasses.replace(CFG.arcos, set_firmware_limits=False),
                              sensors=dataclasses.replace(CFG.sensors, sonar_index={}))
    base, line = rig(cfg=cfg, line={"config": config_data(0)})
    base.connect(timeout=5)
    assert line.names()[3:] == [1, 18, 4, 11, 21]
    base.close()


def test_subclass_is_compared_ignoring_case_and_warned_about(rig):
    """SYNC2's subclass against the configuration's: "P3DX" is fine, "p2de" is warned about."""
    base, _ = rig(line={"subclass": "P3DX", "config": config_data(0)})
    assert base.connect(timeout=5).subclass == "P3DX" and base.warnings == []
    base.close()
    base, _ = rig(line={"subclass": "p2de", "config": config_data(0)})
    base.connect(timeout=5)
    assert base.warnings == [f"{URL}: the robot says subclass 'p2de', the configuration pioneer3dx is for "
                             f"'p3dx': check --base"]
    base.close()


def test_a_garbled_sync2_reply_is_a_warning_and_no_names(rig):
    """A SYNC2 echo whose strings cannot be read: the handshake goes on, with a warning."""

    def bad_sync2(line, cmd):
        if cmd == ac.Command(2) and line.next_sip is None:
            line.stage = 3
            line.emit(b"\x02no-terminator")
            return True
        return False

    base, _ = rig(line={"script": bad_sync2, "config": config_data(0)})
    info = base.connect(timeout=5)
    assert (info.name, info.robot_class, info.subclass) == ("", "", "")
    assert len(base.warnings) == 1 and base.warnings[0].startswith(f"{URL}: SYNC2 reply: ")
    assert base.status.ready
    base.close()
