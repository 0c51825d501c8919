"""The live view through the commands: `omniservo sim --viz` serves a Foxglove WebSocket while the run goes,
says where on a line of its own, and a Foxglove client that subscribes receives the camera, odometry and
controller channels (`omniservo run --viz` across hosts: tests/test_netns.py). A live view off loopback
is refused (a Foxglove WebSocket has no authentication)."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from omniservo.bus import BusError, free_port

ROOT = Path(__file__).resolve().parent.parent
WANT = {"/camera/image", "/base/odom", "/controller/state"}


async def foxglove_client(url: str, want: set[str], timeout: float, alive=lambda: True) -> dict[str, int]:
    """Connect (retrying while the server starts), subscribe to ``want`` as they are advertised, count the
    binary message frames (opcode 1: subscription id, log time, payload) per topic. A connection the
    server drops (a client too slow for the stream on a loaded machine) is made again; the counts stay.
    Gives up when ``alive()`` turns false (the serving process ended)."""
    import websockets

    deadline = time.monotonic() + timeout
    got: dict[str, int] = {}
    while set(got) != want and time.monotonic() < deadline and alive():
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                          max_size=None)
        except OSError:
            await asyncio.sleep(0.2)  # not listening yet
            continue
        try:
            await _session(ws, want, got, deadline)
        except websockets.ConnectionClosed:
            await asyncio.sleep(0.2)
    return got


async def _session(ws, want: set[str], got: dict[str, int], deadline: float) -> None:
    subs: dict[int, str] = {}
    async with ws:
        while time.monotonic() < deadline and set(got) != want:
            msg = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    new = []
                    for ch in m["channels"]:
                        if ch["topic"] in want and ch["topic"] not in subs.values():
                            sid = len(subs) + 1
                            subs[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                            assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif msg[0] == 1:
                sid = struct.unpack_from("<I", msg, 1)[0]
                if sid in subs:
                    got[subs[sid]] = got.get(subs[sid], 0) + 1


@pytest.mark.slow
@pytest.mark.sil
def test_omniservo_sim_viz_serves_camera_odometry_and_controller_to_a_foxglove_client(tmp_path):
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "omniservo", "sim", "--viz", "--viz-port", str(port),
                          "--scenario", "close_start", "--no-report", "--timeout", "60",
                          "--out", str(tmp_path)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        got = asyncio.run(foxglove_client(f"ws://127.0.0.1:{port}", WANT, timeout=150,
                                          alive=lambda: p.poll() is None))
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
        reader.join(timeout=10)  # the reader owns stderr to its end
    assert set(got) == WANT and all(n > 0 for n in got.values()), (got, "".join(lines[-12:]))
    assert any(re.fullmatch(rf"omniservo sim: live view: connect Foxglove to ws://127\.0\.0\.1:{port}\n", ln)
               for ln in lines), lines[:5]


def test_a_live_view_off_loopback_is_refused():
    from omniservo.viz import LiveView

    with pytest.raises(BusError, match="not authenticated"):
        LiveView("r", port=0, host="0.0.0.0")
