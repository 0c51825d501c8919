"""Fault injection: the byte-stream faults as pure functions, then timed events on the live fakes."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fake_pioneer import FAST, Client, opened, parse_sip, pkt
from test_fake_rover import ARM, Conn

from sim_hw.fake_pioneer import FakePioneer
from sim_hw.fake_rover import FakeRover
from sim_hw.faults import ByteFaults, FaultConfig, FaultEvent
from sim_hw.world import DiffDriveWorld, WorldConfig


def quiet(m: str) -> None:
    pass


# --------------------------------------------------------------------------- pure


def test_drop_and_corrupt_rates_and_one_bit_per_corrupted_byte():
    data = bytes(range(256)) * 40
    f = ByteFaults(0.0, 0.05, 0.0, np.random.default_rng(1))
    out = f.mangle(data)
    assert 0.04 * len(data) < len(data) - len(out) < 0.06 * len(data) and f.dropped == len(data) - len(out)
    g = ByteFaults(0.02, 0.0, 0.0, np.random.default_rng(2))
    out = g.mangle(data)
    diff = [a ^ b for a, b in zip(data, out, strict=True) if a != b]
    assert len(diff) == g.corrupted and 0.01 * len(data) < len(diff) < 0.03 * len(data)
    assert all(bin(d).count("1") == 1 for d in diff)


@settings(max_examples=50)
@given(st.lists(st.binary(min_size=1, max_size=20), min_size=1, max_size=10), st.floats(0.0, 0.5),
       st.integers(0, 100))
def test_latency_keeps_order_and_releases_nothing_early(chunks, latency, seed):
    f = ByteFaults(0.0, 0.0, latency, np.random.default_rng(seed))
    for i, c in enumerate(chunks):
        f.push(c, now=i * 0.01)
    assert f.pop_ready(latency - 1e-6) == b""
    assert f.pop_ready(len(chunks) * 0.01 + latency) == b"".join(chunks)


def test_same_seed_same_faults():
    cfg = FaultConfig(corrupt_rate=0.1, drop_rate=0.1, seed=5)
    outs = []
    for _ in range(2):
        f = ByteFaults(cfg.corrupt_rate, cfg.drop_rate, 0.0, np.random.default_rng(cfg.seed))
        outs.append(f.mangle(bytes(500)))
    assert outs[0] == outs[1]


def test_fault_config_errors_name_the_field():
    with pytest.raises(ValueError, match="drop_rate"):
        FaultConfig.from_dict({"drop_rate": 1.5})
    with pytest.raises(ValueError, match="unknown key"):
        FaultConfig.from_dict({"dorp_rate": 0.1})
    with pytest.raises(ValueError, match=r"events\[0\].*action 'explode'"):
        FaultConfig.from_dict({"events": [{"at": 1.0, "action": "explode"}]})
    cfg = FaultConfig.from_dict({"latency": 0.1, "direction": "tx",
                                 "events": [{"at": 0.5, "action": "stall", "left": True, "duration": 1}]})
    assert cfg.events == [FaultEvent(at=0.5, action="stall", duration=1, left=True)]


# --------------------------------------------------------------------------- live


def _pioneer(tmp_path, **faults):
    world = DiffDriveWorld(WorldConfig(**FAST))
    fp = FakePioneer(world, symlink=str(tmp_path / "tty"), faults=faults, log=quiet)
    return fp, world


def robust_handshake(c: Client, tries: int = 20) -> None:
    """Like ARIA: SYNC0..2 with retries, back to SYNC0 on anything unexpected."""
    for _ in range(tries):
        ok = True
        for cmd in (0, 1, 2):
            c.send(cmd)
            try:
                d = c.wait_for(lambda d: d[0] in (0, 1, 2), timeout=0.5)
            except AssertionError:
                ok = False
                break
            if d[0] != cmd:
                ok = False
                break
        if ok:
            c.send(1, 1)
            try:
                c.sip(timeout=1.0)
                return
            except AssertionError:
                pass
    raise AssertionError("no handshake through the faulty line")


def test_corrupted_line_still_works_and_bad_packets_are_ignored(tmp_path):
    fp, world = _pioneer(tmp_path, corrupt_rate=0.01, drop_rate=0.005, seed=3)
    with fp:
        port = serial.serial_for_url(fp.pty_path, timeout=0.05)
        c = Client(port)
        robust_handshake(c)
        for _ in range(30):  # like a driver re-sending at 10 Hz
            c.send(4, 1)
            c.send(11, 200)
            c.packets(0.1)
        assert world.target_velocity[0] == pytest.approx(0.2)
        assert fp.links[0].rx.corrupted > 0
        st_ = fp.status()
        assert st_["bad_checksums"] + st_["junk_bytes"] > 0
        port.close()


def test_added_latency_delays_both_directions(tmp_path):
    fp, world = _pioneer(tmp_path, latency=0.25)
    with fp:
        port = serial.serial_for_url(fp.pty_path, timeout=0.05)
        c = Client(port)
        t0 = time.monotonic()
        c.send(0)
        assert c.wait_for(lambda d: True, timeout=2.0) == b"\x00"
        assert time.monotonic() - t0 >= 0.45
        port.close()


def test_mute_stall_bump_and_stop_button_events(tmp_path):
    world = DiffDriveWorld(WorldConfig(**FAST))
    events = [
        {"at": 1.0, "action": "mute", "duration": 0.6},
        {"at": 2.0, "action": "stall", "right": True, "duration": 0.5},
        {"at": 2.7, "action": "bump", "front": 1, "rear": 4, "duration": 0.4},
        {"at": 3.3, "action": "stop_button"},
    ]
    with FakePioneer(world, pty=True, faults={"events": events}, log=quiet) as fp:
        port = serial.serial_for_url(fp.pty_path, timeout=0.05)
        c = Client(port)
        opened(c)
        t0 = time.monotonic()
        log = []
        while time.monotonic() - t0 < 3.0:
            c.send(0)
            for d in c.packets(0.1):
                if d[0] in (0x32, 0x33):
                    log.append((time.monotonic(), parse_sip(d)))
        # a gap of at least 0.5 s in the SIP stream while muted
        times = [t for t, _ in log]
        assert max(b - a for a, b in zip(times, times[1:], strict=False)) > 0.45
        assert any(s["stall"] & 0x0100 and not s["stall"] & 1 for _, s in log)  # right wheel only
        assert any((s["stall"] >> 9) & 0x7F == 1 and (s["stall"] >> 1) & 0x7F == 4 for _, s in log)
        s = parse_sip(c.wait_for(lambda d: d[0] in (0x32, 0x33) and parse_sip(d)["flags"] & 0x20, 3.0))
        assert s["flags"] & 1 == 0 and fp.stop_button
        kinds = [(a, e) for _, a, e in fp._faults.fired]
        assert ("mute", "end") in kinds and ("stall", "end") in kinds and ("stop_button", "start") in kinds
        port.close()


def test_reopened_pty_link_is_a_new_device_behind_the_same_symlink(tmp_path):
    world = DiffDriveWorld(WorldConfig(**FAST))
    link = tmp_path / "ttyUSB0"
    with FakePioneer(world, symlink=str(link), faults={"events": [{"at": 1.0, "action": "reopen_link"}]},
                     log=quiet) as fp:
        first = os.readlink(link)
        port = serial.serial_for_url(str(link), timeout=0.05)
        c = Client(port)
        opened(c)
        c.send(11, 200)
        deadline = time.monotonic() + 3
        while os.readlink(link) == first and time.monotonic() < deadline:
            time.sleep(0.05)
        assert os.readlink(link) != first
        time.sleep(0.2)
        assert not fp.connected and world.target_velocity == (0.0, 0.0)
        with pytest.raises(serial.SerialException):  # the old device is gone: reads fail
            for _ in range(20):
                port.read(100)
                port.write(pkt(0))
        port.close()
        port2 = serial.serial_for_url(str(link), timeout=0.05)
        c2 = Client(port2)
        opened(c2)
        port2.close()


def test_tcp_drop_client_event_closes_the_socket():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakePioneer(world, tcp_port=0, faults={"events": [{"at": 0.8, "action": "drop_client"}]},
                     log=quiet) as fp:
        s = socket.create_connection(("127.0.0.1", fp.tcp_port))
        c = Client(s)
        opened(c)
        s.settimeout(3.0)
        data = b"x"
        while data:
            data = s.recv(4096)
        t0 = time.monotonic()
        while fp.connected and time.monotonic() - t0 < 1.0:
            time.sleep(0.02)
        assert not fp.connected
        s.close()


def test_rover_counts_corrupted_frames_and_still_answers():
    world = DiffDriveWorld(WorldConfig(**FAST))
    with FakeRover(world, udp_port=0, ready_delay=0.0, faults={"corrupt_rate": 0.01, "direction": "rx",
                                                              "seed": 2}, log=quiet) as r:
        c = Conn("udp", r.udp_port)
        acks = 0
        for _ in range(30):
            c.command(ARM, 1)
            acks += sum(1 for m in c.read(0.05) if m[0] == 77)
        assert acks >= 10
        assert r.status()["rx_errors"] >= 1
        assert r.links[0].rx.corrupted > 0
        c.close()
