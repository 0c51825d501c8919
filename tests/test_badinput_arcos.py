"""Bad bytes from a Pioneer: the ARCOS decoders on any input, and a connected
:class:`robot_driver.arcos_base.ArcosBase` fed line noise, forged and truncated packets over a real
pseudo-terminal while it polls.

The live test puts a relay between the driver and sim_hw's fake Pioneer: the driver opens the slave side
of a pty exactly like ``/dev/ttyUSB0``; the relay copies bytes both ways to the fake's TCP port, injects
garbage toward the driver and keeps everything the driver wrote. The driver's bytes are split into
packets by a few lines of framing written here (no checksum, no codec): while the test only polls,
the driver may send keep-alives and zero velocity, nothing else, whatever arrives.
"""

from __future__ import annotations

import os
import pty
import select
import socket
import threading
import time
import tty

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_driver import arcos
from robot_driver.arcos_base import ArcosBase
from robot_driver.base import BaseDisconnected, BaseError
from robot_driver.models import load_base_config
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.world import DiffDriveWorld, WorldConfig

CFG = load_base_config("pioneer3dx")


# ------------------------------------------------------------------------------------------ decoders


@given(st.binary(max_size=260))
def test_decoders_raise_only_arcos_error(data):
    for f in (arcos.unframe, arcos.decode_sip, arcos.decode_config, arcos.decode_sync2_reply,
              arcos.decode_command_data):
        try:
            f(data)
        except arcos.ArcosError as e:
            assert str(e)


@given(st.sampled_from(sorted(arcos.SIP_TYPES)), st.binary(max_size=198))
def test_any_sip_body_decodes_or_is_refused(t, body):
    try:
        sip = arcos.decode_sip(bytes([t]) + body)
    except arcos.ArcosError as e:
        assert "SIP" in str(e)
    else:
        assert 0 <= sip.xpos <= 0x7FFF and 0 <= sip.ypos <= 0x7FFF


@given(st.lists(st.binary(max_size=300), max_size=20))
def test_parser_holds_back_at_most_one_packet(chunks):
    p = arcos.PacketParser()
    for c in chunks:
        p.feed(c)
        assert p.pending <= 3 + arcos.MAX_COUNT  # header + COUNT + at most 200 bytes: memory is bounded
    while p.pending:
        before = p.pending
        p.expire()
        assert p.pending < before  # expiring always makes progress: no spin


# ------------------------------------------------------------------------------------- a live link


def ck(data: bytes) -> int:
    """The ARCOS checksum, written out here: big-endian word sum, odd byte XORed in."""
    c = 0
    for i in range(0, len(data) - 1, 2):
        c = (c + (data[i] << 8 | data[i + 1])) & 0xFFFF
    if len(data) % 2:
        c ^= data[-1]
    return c


def pack(data: bytes, good: bool = True) -> bytes:
    c = ck(data) ^ (0 if good else 0x0101)
    return b"\xfa\xfb" + bytes([len(data) + 2]) + data + bytes([c >> 8, c & 0xFF])


def split_packets(raw: bytes) -> list[bytes]:
    """DATA of every 0xFA 0xFB COUNT ... packet in what the driver wrote (the driver writes whole ones)."""
    out, i = [], 0
    while True:
        i = raw.find(b"\xfa\xfb", i)
        if i < 0 or i + 3 > len(raw):
            return out
        n = raw[i + 2]
        out.append(raw[i + 3 : i + 1 + n])
        i += 3 + n


def motion_commands(raw: bytes) -> list[tuple[int, int]]:
    """(command, argument) of every packet the driver wrote that is not a keep-alive or a zero velocity."""
    bad = []
    for d in split_packets(raw):
        if not d:
            continue
        cmd = d[0]
        arg = d[2] | d[3] << 8 if len(d) >= 4 and d[1] in (0x3B, 0x1B) else None
        if cmd == 0 and len(d) == 1:  # PULSE
            continue
        if cmd in (11, 21, 32) and arg == 0:  # VEL 0, RVEL 0, VEL2 0
            continue
        bad.append((cmd, arg if arg is not None else -1))
    return bad


class Relay:
    """pty (the driver's side) ⇄ TCP (the fake's side); ``inject`` writes bytes toward the driver."""

    def __init__(self, tcp_port: int) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.sock = socket.create_connection(("127.0.0.1", tcp_port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.from_driver = bytearray()
        self.lock = threading.Lock()
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            try:
                r, _, _ = select.select([self.master, self.sock], [], [], 0.02)
            except (OSError, ValueError):
                return
            if self.master in r:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""
                if data:
                    with self.lock:
                        self.from_driver += data
                    self.sock.sendall(data)
            if self.sock in r:
                data = self.sock.recv(4096)
                if not data:
                    return
                self.inject(data)

    def inject(self, data: bytes) -> None:
        with self.lock:
            os.write(self.master, data)

    def mark(self) -> int:
        with self.lock:
            return len(self.from_driver)

    def since(self, mark: int) -> bytes:
        with self.lock:
            return bytes(self.from_driver[mark:])

    def close(self) -> None:
        self.running = False
        self.thread.join(1.0)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


class Rig:
    def __init__(self) -> None:
        self.world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
        self.fake = FakePioneer(self.world, "p3dx", tcp_port=0, log=lambda m: None).start()
        self.relay = Relay(self.fake.tcp_port)
        self.base = ArcosBase(self.relay.path, CFG, sync_wait=0.3, config_wait=0.3)
        self.disconnects = 0

    def ensure_connected(self) -> None:
        if not self.base.connected:
            self.base.connect(timeout=8.0)

    def close(self) -> None:
        self.base.close()
        self.relay.close()
        self.fake.stop()


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    r.ensure_connected()
    yield r
    r.close()


SIP_LIKE = st.builds(lambda t, body: bytes([t]) + body, st.sampled_from(sorted(arcos.SIP_TYPES)),
                     st.binary(max_size=80))
GARBAGE = st.lists(
    st.one_of(
        st.binary(min_size=1, max_size=200),  # line noise
        SIP_LIKE.map(pack),  # well-framed packets of any content (forged SIPs)
        st.binary(min_size=1, max_size=60).map(lambda d: pack(d, good=False)),  # wrong checksum
        SIP_LIKE.map(pack).flatmap(lambda p: st.integers(1, len(p) - 1).map(lambda n: p[:n])),  # cut
        st.integers(1, 40).map(lambda n: b"\xfa\xfb\xc8" * n),  # headers promising 200 bytes, again and again
        st.just(b"\xfa\xfb\x02\x00\x00"),  # COUNT below the minimum
        st.binary(max_size=4).map(lambda d: b"\xfa\xfb\xff" + d),  # COUNT above the maximum
    ),
    min_size=1,
    max_size=6,
)


@pytest.mark.slow
@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(garbage=GARBAGE)
def test_garbage_on_a_live_link_never_escapes_and_never_moves_the_robot(rig, garbage):
    rig.ensure_connected()
    mark = rig.relay.mark()
    for g in garbage:
        rig.relay.inject(g)
    end = time.monotonic() + 0.12
    while time.monotonic() < end:
        t = time.monotonic()
        try:
            rig.base.poll(0.03)
        except BaseDisconnected:
            rig.disconnects += 1  # the documented error (a forged SIP stream can hide the real one)
            break
        assert time.monotonic() - t < 0.5  # no hang inside poll
        assert rig.base.parser.pending <= 3 + arcos.MAX_COUNT
    time.sleep(0.02)
    assert motion_commands(rig.relay.since(mark)) == []
    assert rig.world.target_velocity == (0.0, 0.0)


@pytest.mark.slow
def test_a_flood_of_noise_is_bounded_and_the_link_recovers(rig):
    rig.ensure_connected()
    mark = rig.relay.mark()
    noise = bytes((i * 37 + 11) % 256 for i in range(64 * 1024)).replace(b"\xfa", b"\x00")
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            rig.relay.inject(noise[:4096])
            time.sleep(0.005)

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    polled, lost = 0, False
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            try:
                rig.base.poll(0.02)
            except BaseError:
                lost = True
                break
            polled += 1
            assert rig.base.parser.pending <= 3 + arcos.MAX_COUNT
    finally:
        stop.set()
        th.join(1.0)
    assert polled > 10 or lost
    assert motion_commands(rig.relay.since(mark)) == []
    assert rig.world.target_velocity == (0.0, 0.0)
    rig.ensure_connected()
    assert rig.base.poll(0.5)  # real SIPs again after the noise
    assert rig.base.parser.stats.junk_bytes > 100_000
    mark = rig.relay.mark()
    rig.base.send_velocity(0.1, 0.0)  # the check above sees a real command
    rig.base.stop()
    time.sleep(0.05)
    assert motion_commands(rig.relay.since(mark)) == [(11, 100)]
