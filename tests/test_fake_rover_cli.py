"""``omniservo sim base mavlink`` as a real process: UDP out to a listening ground station, TCP, the boot
options."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest
from test_fake_rover import ARM, FAILED, Conn, Mav


def _free_port(kind: int) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_sim_base_mavlink_sends_to_a_listening_ground_station():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    port = gcs.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniservo", "sim", "base", "mavlink", "--udp", f"127.0.0.1:{port}",
         "--ready-delay", "30", "--status-period", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        mav = Mav()
        heartbeats, vehicle = [], None
        end = time.monotonic() + 10
        while not heartbeats and time.monotonic() < end:
            try:
                data, vehicle = gcs.recvfrom(65536)
            except TimeoutError:
                continue
            heartbeats = [m for m in mav.parse(data) if m[0] == 0]
        assert heartbeats and heartbeats[0][1:3] == (1, 1) and heartbeats[0][3][1] == 10
        # answer to the address it sends from, like a ground station listening with udpin
        gcs.sendto(mav.pack(76, 1, 0, 0, 0, 0, 0, 0, ARM, 1, 1, 0), vehicle)
        acks = []
        end = time.monotonic() + 3
        while not acks and time.monotonic() < end:
            try:
                data, _ = gcs.recvfrom(65536)
            except TimeoutError:
                continue
            acks = [m for m in mav.parse(data) if m[0] == 77]
        assert acks and acks[0][3][:2] == (ARM, FAILED)  # not ready for 30 s
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        gcs.close()
    assert proc.returncode == 0, out
    assert f"udp → 127.0.0.1:{port}" in out and "stopped after" in out


def test_sim_base_mavlink_tcp():
    port = _free_port(socket.SOCK_STREAM)
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniservo", "sim", "base", "mavlink", "--tcp", str(port),
         "--ready-delay", "0", "--status-period", "0", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 10
        c = None
        while c is None and time.monotonic() < end:
            try:
                c = Conn("tcp", port)
            except ConnectionRefusedError:
                time.sleep(0.05)
        assert c is not None
        assert c.wait(0, timeout=3)[1] == 10
        c.command(ARM, 1)
        assert c.ack(ARM) == 0
        c.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out


@pytest.mark.slow
def test_sim_base_mavlink_boot_options():
    port = _free_port(socket.SOCK_STREAM)
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniservo", "sim", "base", "mavlink", "--tcp", str(port), "--boot", "sitl",
         "--initialising", "3", "--manual-arm", "3.5", "--ready-delay", "30", "--prearm-report", "0.5",
         "--status-period", "0.5", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 10
        c = None
        while c is None and time.monotonic() < end:
            try:
                c = Conn("tcp", port)
            except ConnectionRefusedError:
                time.sleep(0.05)
        assert c is not None
        assert c.wait(0, timeout=3)[0] == 16  # INITIALISING (--initialising), not MANUAL yet
        c.wait(0, lambda f: f[0] == 0, timeout=8)  # then MANUAL
        c.read(1.0)
        texts = c.texts()
        assert "ArduPilot Ready" in texts
        assert "PreArm: Accels inconsistent" in texts  # unasked, every --prearm-report s while settling
        assert "PreArm: AHRS: waiting for home" not in texts  # MANUAL needs no position...
        c.command(ARM, 1)
        assert c.ack(ARM) == 0  # ...and arms after --manual-arm, long before --ready-delay (30 s)
        c.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "(initialising)" in out  # the status line says where the boot is


def test_sim_base_mavlink_rejects_a_boot_out_of_order():
    p = subprocess.run([sys.executable, "-m", "sim_hw.cli", "mavlink", "--tcp", "0", "--boot", "fast",
                        "--manual-arm", "9", "--duration", "1"], capture_output=True, text=True, timeout=30)
    assert p.returncode != 0
    assert "initialising_s <= manual_arm_s <= prearm_s" in p.stderr
