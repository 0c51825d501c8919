"""``omniservo sim base pioneer`` as a real process: serve a pty symlink, take a client, stop on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import serial
from test_fake_pioneer import Client, parse_sip


def test_sim_base_pioneer_process_on_a_pty_symlink(tmp_path):
    link = tmp_path / "ttyP3"
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniservo", "sim", "base", "pioneer", "--model", "p2de", "--pty", str(link),
         "--status-period", "0.3", "--seed", "4"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while not link.is_symlink() and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert link.is_symlink(), "the fake did not make its symlink"
        port = serial.serial_for_url(str(link), baudrate=9600, timeout=0.1)
        c = Client(port)
        assert c.handshake() == ("omniservo-sim", "Pioneer", "p2de")
        c.send(4, 1)
        c.send(11, 250)
        c.packets(0.8)
        s = c.sip()
        assert s["type"] == 0x33 and s["lvel"] > 0 and s["x"] > 0
        c.send(2, 1)
        port.close()
        time.sleep(0.4)
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "serving pty /dev/pts/" in out and str(link) in out
    assert "OPEN" in out and "stopped after" in out
    assert not os.path.lexists(link)  # the symlink is removed on exit
    assert parse_sip  # the client is the one of test_fake_pioneer


def test_sim_base_stops_on_sigterm_whenever_it_lands(tmp_path):
    """SIGTERM at different points of the serving loop: the process stops cleanly every time (the
    handler only sets a flag; see tests/test_node_signals.py for the lock it must not take)."""
    for i in range(6):
        link = tmp_path / f"ttyT{i}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "omniservo", "sim", "base", "pioneer", "--pty", str(link),
             "--status-period", "0.01"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            t0 = time.monotonic()
            while not link.is_symlink() and time.monotonic() - t0 < 10:
                time.sleep(0.02)
            assert link.is_symlink(), "the fake did not make its symlink"
            time.sleep(0.05 + 0.013 * i)  # land at different points of the loop
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, out
        assert "stopped after" in out
