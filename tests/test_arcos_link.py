"""The ARCOS link and handshake over a real pseudo-terminal and a real TCP socket, against a small
ARCOS server written here from the protocol facts (its own framing, checksum and SIP layout: it does
not use ``robot_driver.arcos``), and the fault matrix with the time each fault takes to stop the base.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import struct
import threading
import time

import pytest

from robot_driver.arcos_base import ArcosBase
from robot_driver.base import BaseDisconnected, BaseError
from robot_driver.driver import DriverLoop
from robot_driver.models import load_base_config

# ----------------------------------------------------------------------------- the in-test server


def _ck(data: bytes) -> int:
    s = 0
    for k in range(0, len(data) - 1, 2):
        s = (s + (data[k] * 256 + data[k + 1])) % 65536
    if len(data) % 2:
        s ^= data[-1]
    return s


def _pkt(data: bytes, good: bool = True) -> bytes:
    c = _ck(data) ^ (0 if good else 0x0101)
    return bytes([0xFA, 0xFB, len(data) + 2]) + data + bytes([c // 256, c % 256])


class MiniArcos:
    """A Pioneer that answers SYNC0-2, OPEN, CLOSE, ENABLE, VEL, RVEL, VEL2, E_STOP, CONFIG, PULSE and
    streams minimal SIPs (with the ROTVEL extension when ``extensions``). Velocities take effect at
    once; the pose integrates in mm and 2π/4096 angle units with DistConvFactor ``dist``.

    ``transport="pty"``: ``self.path`` is the slave device. ``transport="tcp"``: ``self.url`` is
    ``socket://127.0.0.1:PORT``; the server accepts a new client after one goes away.
    Fault knobs: ``silent_syncs`` (ignore the first N SYNC0), ``sip_enabled``, ``bad_every`` (every
    N-th SIP with a bad checksum), ``junk`` (random bytes before each SIP), ``answer_config``,
    ``start_open`` (already streaming SIPs from an earlier client), :meth:`drop` (close the line).
    """

    def __init__(self, transport: str = "pty", *, sip_period: float = 0.05, dist: float = 0.485,
                 subclass: str = "p3dx", start_xy_raw: tuple[int, int] = (0, 0), extensions: bool = True,
                 answer_config: bool = True, start_open: bool = False, motors_on_open: bool = False):
        self.transport = transport
        self.sip_period = sip_period
        self.dist = dist
        self.subclass = subclass
        self.extensions = extensions
        self.answer_config = answer_config
        self.open = start_open
        self.motors_on_open = motors_on_open
        self.motors = False
        self.vel = 0.0  # mm/s
        self.rvel = 0.0  # deg/s
        self.x = start_xy_raw[0] * dist  # mm
        self.y = start_xy_raw[1] * dist
        self.th = 0.0  # rad
        self.silent_syncs = 0
        self.sip_enabled = True
        self.bad_every = 0
        self.junk = 0
        self.received: list[tuple[float, int, object]] = []  # (monotonic time, cmd, arg)
        self.last_rx = time.monotonic()
        self.watchdog_stops = 0
        self.sips_sent = 0
        self.last_sip_pose = (0.0, 0.0, 0.0)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._conn = None
        self._rng = random.Random(7)
        if transport == "pty":
            self._master, self._slave = os.openpty()
            self.path = os.ttyname(self._slave)
            self.url = self.path
            self._listen = None
        else:
            self._listen = socket.socket()
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind(("127.0.0.1", 0))
            self._listen.listen(1)
            self.url = f"socket://127.0.0.1:{self._listen.getsockname()[1]}"
            self._master = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # transport
    def _fd_ok(self) -> bool:
        return self._master is not None if self.transport == "pty" else self._conn is not None

    def _send(self, data: bytes) -> None:
        try:
            if self.transport == "pty":
                if self._master is not None:
                    os.write(self._master, data)
            elif self._conn is not None:
                self._conn.sendall(data)
        except OSError:
            self._conn = None

    def drop(self) -> None:
        """Close the line: the pty master (the device disappears) or the TCP client connection."""
        with self._lock:
            if self.transport == "pty":
                if self._master is not None:
                    os.close(self._master)
                    self._master = None
            elif self._conn is not None:
                self._conn.close()
                self._conn = None
            self.open = False
            self.vel = self.rvel = 0.0

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.drop()
        if self._listen is not None:
            self._listen.close()
        if self.transport == "pty":
            os.close(self._slave)

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()

    def commands(self, cmd: int) -> list[tuple[float, object]]:
        with self._lock:
            return [(t, a) for t, c, a in self.received if c == cmd]

    def names(self) -> list[int]:
        with self._lock:
            return [c for _, c, _ in self.received]

    # the loop
    def _run(self) -> None:
        next_sip = time.monotonic()
        last = time.monotonic()
        while not self._stop.is_set():
            fds = []
            with self._lock:
                if self.transport == "pty" and self._master is not None:
                    fds = [self._master]
                elif self.transport == "tcp":
                    fds = [self._conn] if self._conn is not None else [self._listen]
            timeout = max(0.0, min(0.02, next_sip - time.monotonic()))
            try:
                r, _, _ = select.select(fds, [], [], timeout) if fds else ([], [], time.sleep(timeout))
            except (OSError, ValueError):
                r = []
            for f in r:
                if f is self._listen:
                    self._conn, _ = self._listen.accept()
                    self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._buf.clear()
                    continue
                try:
                    chunk = os.read(f, 4096) if self.transport == "pty" else f.recv(4096)
                except OSError:
                    chunk = b""
                if not chunk:
                    if self.transport == "tcp":
                        with self._lock:
                            self._conn = None
                            self.open = False
                            self.vel = self.rvel = 0.0
                    continue
                self._buf += chunk
                self._parse()
            now = time.monotonic()
            with self._lock:
                dt = now - last
                last = now
                if self.open and now - self.last_rx > 2.0 and (self.vel or self.rvel):
                    self.vel = self.rvel = 0.0  # firmware watchdog
                    self.watchdog_stops += 1
                if self.motors:
                    self.th += math.radians(self.rvel) * dt
                    self.x += self.vel * math.cos(self.th) * dt
                    self.y += self.vel * math.sin(self.th) * dt
                if self.open and now >= next_sip:
                    next_sip = now + self.sip_period
                    if self.sip_enabled and self._fd_ok():
                        self._send_sip()

    def _send_sip(self) -> None:
        xr = round(self.x / self.dist) % 32768
        yr = round(self.y / self.dist) % 32768
        thr = round(self.th / (2 * math.pi / 4096))
        thr = ((thr + 2048) % 4096) - 2048
        half = math.radians(self.rvel) / 0.0056  # wheel speed difference / 2, mm/s
        lv, rv = round(self.vel - half), round(self.vel + half)
        lv, rv = max(-32768, min(32767, lv)), max(-32768, min(32767, rv))
        flags = 0x01 if self.motors else 0x00
        moving = 0x33 if (self.vel or self.rvel) else 0x32
        body = struct.pack("<BHHhhhBHhHBB", moving, xr, yr, thr, lv, rv, 129, 0, 0, flags, 0, 0)
        body += bytes(5)  # grip, anport, analog, digin, digout
        if self.extensions:
            body += struct.pack("<HBh", 128, 0, round(self.rvel * 10))
        self.sips_sent += 1
        good = not (self.bad_every and self.sips_sent % self.bad_every == 0)
        junk = bytes(self._rng.randrange(256) for _ in range(self.junk))
        self.last_sip_pose = (xr, yr, thr)
        self._send(junk + _pkt(body, good))

    def _parse(self) -> None:
        b = self._buf
        while True:
            i = b.find(b"\xfa\xfb")
            if i < 0:
                del b[: max(0, len(b) - 1)]
                return
            del b[:i]
            if len(b) < 3 or len(b) < 3 + b[2]:
                return
            n = b[2]
            data = bytes(b[3 : 1 + n])
            ck = b[1 + n] * 256 + b[2 + n]
            if n < 3 or _ck(data) != ck:
                del b[:1]
                continue
            del b[: 3 + n]
            self._command(data)

    def _command(self, data: bytes) -> None:
        cmd = data[0]
        arg: object = None
        if len(data) >= 4 and data[1] in (0x3B, 0x1B):
            arg = data[2] + 256 * data[3]
            if data[1] == 0x1B:
                arg = -arg
        with self._lock:
            now = time.monotonic()
            self.last_rx = now
            self.received.append((now, cmd, arg))
            if not self.open:
                if cmd in (0, 1, 2):
                    if cmd == 0 and self.silent_syncs > 0:
                        self.silent_syncs -= 1
                        return
                    if cmd == 2 and arg is not None:
                        return  # CLOSE 1 while not connected: nothing to close
                    if cmd == 2:
                        reply = b"\x02" + b"MiniArcos\x00Pioneer\x00" + self.subclass.encode() + b"\x00"
                        self._send(_pkt(reply))
                    elif cmd == 1 and arg is not None:
                        self.open = True  # OPEN 1 after SYNC2
                        self.motors = self.motors_on_open
                    else:
                        self._send(_pkt(bytes([cmd])))
                return
            if cmd == 2:  # CLOSE
                self.open = False
                self.vel = self.rvel = 0.0
            elif cmd == 4:
                self.motors = bool(arg)
            elif cmd == 11:
                self.vel = float(arg)
            elif cmd == 21:
                self.rvel = float(arg)
            elif cmd == 32:
                u = arg & 0xFFFF
                left = (u >> 8) - 256 if (u >> 8) > 127 else u >> 8
                right = (u & 0xFF) - 256 if (u & 0xFF) > 127 else u & 0xFF
                self.vel = (left + right) * 20 / 2
                self.rvel = math.degrees((right - left) * 20 / 2 * 0.0056)
            elif cmd == 55:
                self.vel = self.rvel = 0.0
            elif cmd == 18 and self.answer_config:
                cfg = (b"\x20Pioneer\x00" + self.subclass.encode() + b"\x00TEST42\x00"
                       + struct.pack("<BHHHHH", 0, 300, 1200, 300, 300, 2000)
                       + b"MiniArcos\x00" + struct.pack("<BBBHHBHHH", 100, 0, 0, 0, 1, 0, 115, 0, 2000))
                self._send(_pkt(cfg))


# ----------------------------------------------------------------------------- helpers

CFG = load_base_config("pioneer3dx")


def make_base(srv: MiniArcos, **kw) -> ArcosBase:
    kw.setdefault("sync_wait", 0.3)
    kw.setdefault("config_wait", 0.5)
    return ArcosBase(srv.url, CFG, **kw)


def run_loop(loop: DriverLoop, seconds: float, u: tuple[float, float] | None = None, period: float = 0.02):
    """Step the loop for ``seconds``, commanding ``u`` every step when given; return the results."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if u is not None:
            loop.command(*u)
        out.append((time.monotonic(), loop.step()))
        time.sleep(period)
    return out


@pytest.fixture(params=["pty", "tcp"])
def server(request):
    with MiniArcos(request.param) as srv:
        yield srv


# ----------------------------------------------------------------------------- handshake


def test_handshake_names_config_enable_and_first_sip(server):
    base = make_base(server)
    info = base.connect(timeout=5)
    try:
        got = (info.protocol, info.name, info.robot_class, info.subclass)
        assert got == ("arcos", "MiniArcos", "Pioneer", "p3dx")
        assert base.config_packet is not None and base.config_packet["watchdog"] == 2000
        assert "serial=TEST42" in info.firmware
        seq = server.names()
        # SYNC0, SYNC1, SYNC2, OPEN, CONFIG..., ENABLE, SONAR 1 (the guard's ring), SETV, SETRV, VEL, RVEL
        assert seq[:4] == [0, 1, 2, 1]
        rest = [c for c in seq[4:] if c != 18]
        assert rest[:6] == [4, 28, 6, 10, 11, 21]
        assert server.commands(4)[0][1] == 1  # ENABLE 1
        assert server.commands(6)[0][1] == 750 and server.commands(10)[0][1] == 100  # SETV, SETRV
        st = base.status
        assert st.connected and st.motors_enabled and st.ready
        assert st.battery_v == pytest.approx(12.8)  # BATTERYX10 extension wins over the u8 field
        assert base.odometry is not None
    finally:
        base.close()
    time.sleep(0.1)  # let the server read the last bytes
    names = server.names()
    tail = names[-4:]
    assert tail == [11, 21, 4, 2]  # VEL 0, RVEL 0, ENABLE 0, CLOSE
    assert server.commands(4)[-1][1] == 0 and server.commands(2)[-1][1] == 1
    assert not server.open
    base.close()  # twice is fine


def test_handshake_retries_after_silence_like_aria():
    with MiniArcos("pty") as srv:
        srv.silent_syncs = 2
        base = make_base(srv, sync_wait=0.2)
        base.connect(timeout=5)
        base.close()
        time.sleep(0.1)
        seq = srv.names()
        # two silent SYNC0, then CLOSE (after 2 failures in a row), then the handshake goes through
        assert seq[:4] == [0, 0, 2, 0]
        assert seq[4:8] == [1, 2, 1, 18]


def test_handshake_closes_a_robot_left_open():
    with MiniArcos("tcp", start_open=True) as srv:
        base = make_base(srv)
        info = base.connect(timeout=5)
        base.close()
        assert info.subclass == "p3dx"
        seq = srv.names()
        assert 2 in seq[: seq.index(1)]  # a CLOSE went out before SYNC1


def test_no_config_answer_is_fine_and_warns_on_other_subclass():
    with MiniArcos("pty", answer_config=False, subclass="p2de") as srv:
        base = make_base(srv, config_wait=0.4)
        info = base.connect(timeout=5)
        base.close()
        assert base.config_packet is None and info.firmware == ""
        assert len(srv.commands(18)) >= 2  # asked again every 200 ms
        assert any("p2de" in w for w in base.warnings)


def test_motors_left_disabled_is_reported_not_ready():
    with MiniArcos("pty") as srv:
        base = make_base(srv, enable_wait=0.3)
        base.connect(timeout=5)
        srv.motors = False  # the robot's STOP button / MOTORS switch
        time.sleep(0.15)
        base.poll(0.1)
        st = base.status
        base.close()
        assert not st.motors_enabled and not st.ready and "motors disabled" in st.faults


# ----------------------------------------------------------------------------- odometry and commands


def test_odometry_unwraps_the_15_bit_counters_in_metres():
    start = (32768 - 200, 32768 - 5)  # x and y just below the roll-over
    with MiniArcos("pty", start_xy_raw=start) as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        x0 = base.odometry.x
        assert x0 == pytest.approx(-200 * 0.485e-3, abs=1e-3)  # read as a signed counter, not 15.8 m
        loop = DriverLoop(base, CFG.limits)
        xs = [r.odometry.x for _, r in run_loop(loop, 1.2, (0.3, 0.0)) if r.odometry]
        base.stop()
        time.sleep(0.15)
        base.poll(0.2)
        base.poll(0.2)  # stationary now: the latest SIP has the final counters
        xr, _, _ = srv.last_sip_pose
        loop.shutdown()
        assert all(b >= a - 1e-9 for a, b in zip(xs, xs[1:], strict=False))  # no jump at the roll-over
        assert xr < 32768 - 200  # the counter wrapped
        assert base.odometry.x == pytest.approx(x0 + ((xr - start[0]) % 32768) * 0.485e-3, abs=1e-6)
        assert base.odometry.x - x0 > 0.15


def test_counter_clockwise_command_turns_left_and_vel_rvel_quantise():
    with MiniArcos("tcp") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        base.send_velocity(0.1234, math.radians(20.4))
        time.sleep(0.4)
        base.poll(0.1)
        th, w = base.odometry.theta, base.odometry.w
        base.close()
        assert srv.commands(11)[-2][1] == 123 and srv.commands(21)[-2][1] == 20
        assert th > 0.05 and w == pytest.approx(math.radians(20), abs=1e-6)  # from the ROTVEL extension


def test_vel2_mode_sends_wheel_speeds():
    import dataclasses

    cfg = dataclasses.replace(CFG, arcos=dataclasses.replace(CFG.arcos, velocity_command="vel2"))
    with MiniArcos("pty") as srv:
        base = ArcosBase(srv.url, cfg, sync_wait=0.3, config_wait=0.3)
        base.connect(timeout=5)
        base.send_velocity(0.2, 0.0)
        base.send_velocity(0.0, -0.112)  # right wheel slower: clockwise
        time.sleep(0.1)
        base.close()
        time.sleep(0.1)
        vals = [a for _, a in srv.commands(32)]
        # 0.2 m/s: both wheels +10 × 20 mm/s; then −0.112 rad/s: left +1, right −1 (0xFF); stop: 0
        assert vals[-3:] == [0x0A0A, 0x01FF, 0]


def test_keepalive_goes_out_at_least_every_half_second():
    with MiniArcos("pty") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits)
        t0 = time.monotonic()
        run_loop(loop, 1.6)
        times = [t for t, c, _ in srv.received if t > t0]
        loop.shutdown()
        gaps = [b - a for a, b in zip([t0, *times], times, strict=False)]
        assert len(times) >= 3 and max(gaps) < 0.5 + 0.2


# ----------------------------------------------------------------------------- the fault matrix


def test_bad_checksums_and_junk_are_dropped_and_counted():
    with MiniArcos("pty") as srv:
        srv.bad_every = 3
        srv.junk = 7
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits)
        res = run_loop(loop, 1.0, (0.2, 0.0))
        loop.shutdown()
        st = base.parser.stats
        assert st.bad_checksum >= 3 and st.junk_bytes >= 7 * 5
        assert all(r.connected for _, r in res)
        assert sum(r.new_odometry for _, r in res) >= 8


def _first_time(res, pred):
    return next((t for t, r in res if pred(r)), None)


def test_port_closed_mid_run_stops_within_bound():
    with MiniArcos("pty") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits, reconnect=False)
        run_loop(loop, 0.5, (0.3, 0.0))
        t_drop = time.monotonic()
        srv.drop()
        res = run_loop(loop, 1.0, (0.3, 0.0))
        t_dis = _first_time(res, lambda r: not r.connected)
        assert t_dis is not None and t_dis - t_drop < 0.5
        assert all(r.u1 == 0 for t, r in res if t >= t_dis)
        assert "read failed" in loop.last_error or "write failed" in loop.last_error
        loop.shutdown()


def test_silent_base_is_stopped_and_reported_within_bound():
    with MiniArcos("tcp") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits, reconnect=False)
        run_loop(loop, 0.5, (0.3, 0.0))
        t_mute = time.monotonic()
        srv.sip_enabled = False
        res = run_loop(loop, 1.5, (0.3, 0.0))
        t_dis = _first_time(res, lambda r: not r.connected)
        assert t_dis is not None and t_dis - t_mute < CFG.arcos.sip_timeout + 0.4
        assert "no SIP" in loop.last_error
        zero_at = [t for t, a in srv.commands(11) if a == 0 and t > t_mute]
        assert zero_at and zero_at[0] - t_mute < CFG.arcos.sip_timeout + 0.4
        assert srv.vel == 0.0


def test_command_stream_stops_base_stopped_within_cmd_timeout():
    with MiniArcos("pty") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits, cmd_timeout=0.5)
        run_loop(loop, 1.0, (0.3, 0.0))
        assert srv.vel > 0
        t_last = time.monotonic()
        res = run_loop(loop, 1.0)
        loop.shutdown()
        t_zero = _first_time(res, lambda r: r.timed_out)
        assert t_zero is not None and 0.4 < t_zero - t_last < 0.5 + 0.2
        zero_at = [t for t, a in srv.commands(11) if a == 0 and t > t_last]
        assert zero_at and zero_at[0] - t_last < 0.5 + 0.2


def test_estop_sends_e_stop_and_latches():
    with MiniArcos("tcp") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits)
        run_loop(loop, 0.5, (0.3, 0.0))
        t_e = time.monotonic()
        loop.estop()
        res = run_loop(loop, 0.5, (0.3, 0.0))
        loop.shutdown()
        assert srv.commands(55) and srv.commands(55)[0][0] - t_e < 0.1
        assert all(a == 0 for t, a in srv.commands(11) if t > t_e)
        assert all(r.estopped and r.u1 == 0 for _, r in res)


def test_reconnect_with_backoff_never_replays_a_stale_command():
    with MiniArcos("tcp") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        loop = DriverLoop(base, CFG.limits, backoff_min=0.2, connect_timeout=2.0)
        run_loop(loop, 0.8, (0.3, 0.0))
        assert srv.vel > 0
        srv.drop()  # the simulator restarts
        t_drop = time.monotonic()
        res = []  # the controller sends nothing more
        while time.monotonic() - t_drop < 4.0 and not any(r.event == "reconnected" for _, r in res):
            res += run_loop(loop, 0.1)
        res += run_loop(loop, 0.3)
        events = [r.event for _, r in res if r.event]
        assert events[0].startswith("disconnected") and "reconnected" in events
        t_back = _first_time(res, lambda r: r.event == "reconnected")
        assert t_back - t_drop < 2.5
        after = [a for t, a in srv.commands(11) if t > t_drop]
        assert after and all(a == 0 for a in after)  # zero first and only zero: nothing replayed
        assert loop.reconnects == 1 and base.connects == 2
        loop.command(0.2, 0.0)
        run_loop(loop, 0.3, (0.2, 0.0))
        loop.shutdown()
        assert any(a > 0 for t, a in srv.commands(11) if t > t_back)


def test_connect_errors_name_the_port():
    with pytest.raises(BaseError, match="cannot open /dev/does-not-exist"):
        ArcosBase("/dev/does-not-exist", CFG).connect(timeout=1)
    master, slave = os.openpty()
    try:
        with pytest.raises(BaseError, match="no answer from"):
            ArcosBase(os.ttyname(slave), CFG, sync_wait=0.3).connect(timeout=1.0)
    finally:
        os.close(master)
        os.close(slave)


def test_poll_after_close_raises_disconnected():
    with MiniArcos("pty") as srv:
        base = make_base(srv)
        base.connect(timeout=5)
        base.close()
        with pytest.raises(BaseDisconnected):
            base.poll()
