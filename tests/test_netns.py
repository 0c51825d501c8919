"""A run across machines: hosts are network namespaces this test makes, the link between them is the relay
(sim_hw.tcp_relay) in a namespace of its own, the bus is the routers' mutual TLS.

    robot 10.61.1.2 ── wan (the relay: 20 ms ± 5 ms one way, 1 % loss) ── 10.61.2.2 station ── 10.61.3.2 ops

Driver, fake base, camera, vision and a recorder on "robot"; controller and the main recorder on
"station" (with the live view); "ops" is an operator's laptop with a certificate of the run: it sends
`omniservo stop`, and it is where the attackers sit. The robot listens on 10.61.1.2; the station dials
it through the relay's address 10.61.2.1 (the launch file's address of the robot).

These tests need root and iproute2 (CI has both; .ci/run installs iproute2 when `ip` is missing): without
them they fail with the reason, they do not skip. Assertions compare against the commanded timeouts with
margins and are measured on the robot's side (its own log, the fake base's ground truth).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from omniservo.certs import make_certs
from omniservo.recorder import read_log
from sim_hw.netns import Hosts

pytestmark = [pytest.mark.slow, pytest.mark.sil]

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
CMD_TIMEOUT = 0.5
BASE_PERIOD = 0.1  #: s, the ARCOS cycle
MARGIN = 0.4  #: s, for a loaded machine
DELAY, JITTER, LOSS = 0.020, 0.005, 0.01


class Net:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.hosts = Hosts(["robot", "wan", "station", "ops"])
        h = self.hosts
        h.link("robot", "10.61.1.2", "wan", "10.61.1.1")
        h.link("wan", "10.61.2.1", "station", "10.61.2.2")
        h.link("station", "10.61.3.1", "ops", "10.61.3.2")
        h.route("ops", "10.61.2.0/24", "10.61.3.1")
        self.certs = tmp / "certs"
        make_certs(self.certs, [("robot", ["10.61.2.1", "10.61.1.2"]), ("station", ["10.61.2.2"]),
                                ("ops", [])])
        self.relay = None
        self.relay_lines: list[str] = []

    def launch(self, scenario: str, start=None, timeout=90) -> Path:
        f = self.tmp / f"{scenario}.yaml"
        f.write_text(
            f"sim: {scenario}\n" + (f"start: {list(start)}\n" if start else "")
            + f"cmd_timeout: {CMD_TIMEOUT}\ntimeout: {timeout}\nout: runs\n"
            "hosts:\n  robot: {address: 10.61.2.1, listen: 10.61.1.2}\n  station: 10.61.2.2\n"
            "nodes:\n  driver: {host: robot}\n  camera: {host: robot}\n  vision: {host: robot}\n"
            "  recorder.robot: {host: robot}\n  controller: {host: station}\n  recorder: {host: station}\n"
            f"bus:\n  certs: {self.certs}\n  wait: 90\n"
        )
        return f

    def start_relay(self, seed=1):
        self.relay = self.hosts.popen(
            "wan", [PY, "-m", "sim_hw.tcp_relay", "--listen", "10.61.2.1:7447", "--target", "10.61.1.2:7447",
                    "--delay", str(DELAY), "--jitter", str(JITTER), "--loss", str(LOSS), "--seed", str(seed)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
        assert self.relay.stdout.readline().startswith("relay listening")

    def relay_cmd(self, cmd: str) -> int:
        self.relay.stdin.write(cmd + "\n")
        self.relay.stdin.flush()
        word, ns = self.relay.stdout.readline().split()
        assert word == cmd
        return int(ns)

    def run(self, host: str, launch: Path, run_id: str, *extra: str) -> tuple[subprocess.Popen, list[str]]:
        p = self.hosts.popen(host, [PY, "-m", "omniservo", "run", "--config", str(launch), "--host", host,
                                    "--run-id", run_id, "--no-report", *extra],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=self.tmp)
        lines: list[str] = []

        def read():
            for chunk in iter(p.stderr.readline, ""):
                lines.extend(x for x in chunk.split("\r") if x.strip())

        threading.Thread(target=read, daemon=True).start()
        return p, lines

    def close(self):
        self.hosts.close()


@pytest.fixture
def net(tmp_path):
    n = Net(tmp_path)
    try:
        yield n
    finally:
        n.close()


def _wait(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _finish(p: subprocess.Popen, timeout=120) -> str:
    """Wait for a run and return its stdout (the summary; stderr belongs to the reader thread)."""
    p.wait(timeout=timeout)
    return p.stdout.read()


def _no_key_in_any_file(net: Net, folders: list[Path]):
    """No private key (nor certificate) bytes in any file a run wrote: logs, MCAPs, reports."""
    secrets = []
    for f in net.certs.iterdir():
        body = [ln for ln in f.read_text().splitlines() if ln and not ln.startswith("-----")]
        secrets.append(body[0].encode())  # the first 64 base64 characters of the DER
    for d in folders:
        for f in d.rglob("*"):
            if f.is_file():
                data = f.read_bytes()
                assert b"PRIVATE KEY" not in data, f
                for s in secrets:
                    assert s not in data, f


ROGUE = r"""
import json, sys, time, zenoh
sys.path.insert(0, ".")
from omniservo import messages as M
from omniservo.bus import Bus, BusConfig
from omniservo.certs import TlsFiles
run, certs, tmp = sys.argv[1], sys.argv[2], sys.argv[3]
ep = "tls/10.61.2.2:7447"
def raw(endpoint, ca=None, cert=None, key=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"'); c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", "3000"); c.insert_json5("connect/exit_on_failure", "true")
    t = {}
    if ca: t["root_ca_certificate"] = ca
    if cert: t.update(connect_certificate=cert, connect_private_key=key)
    if t: c.insert_json5("transport/link/tls", json.dumps(t))
    try:
        return zenoh.open(c)
    except Exception:
        return None
out = {}
cmd = M.encode(M.VelocityCommand(seq=1, stamp=M.now_ns(), u1=0.3, u2=0.777))
for name, a in {"plain": ("tcp/10.61.2.2:7447",), "nocert": (ep, certs + "/ca.crt"),
                "otherca": (ep, tmp + "/oca.crt", tmp + "/evil.crt", tmp + "/evil.key"),
                "otherca_trusting": (ep, certs + "/ca.crt", tmp + "/evil.crt", tmp + "/evil.key")}.items():
    s = raw(*a)
    n = [0]
    if s is not None:
        s.declare_subscriber(f"omniservo/{run}/camera/**", lambda _s: n.__setitem__(0, n[0] + 1))
        for i in range(20):
            s.put(f"omniservo/{run}/controller/cmd_vel", cmd,
                  attachment=M.envelope(i, M.now_ns(), "VelocityCommand"))
            rq = M.encode(M.ServoRestart(seq=i, stamp=M.now_ns(), source="rogue"))
            s.put(f"omniservo/{run}/controller/restart", rq,
                  attachment=M.envelope(i, M.now_ns(), "ServoRestart"))
            time.sleep(0.05)
        out[name] = {"connected": bool(list(s.info.routers_zid())), "camera": n[0]}
        s.close()
    else:
        out[name] = {"connected": False, "camera": 0}
b = Bus(BusConfig(run_id=run, mode="client", connect=(ep,), tls=TlsFiles.in_dir(certs, "ops"),
                  connect_timeout=20))
n = [0]
b.subscribe("camera/image", lambda r: n.__setitem__(0, n[0] + 1))
t = time.monotonic()
while n[0] == 0 and time.monotonic() - t < 20:
    time.sleep(0.05)
out["ops"] = {"connected": True, "camera": n[0]}
b.close()
print(json.dumps(out))
"""

VIZ = r"""
import asyncio, json, struct, sys, time
import websockets
want = {"/camera/image", "/base/odom", "/controller/state"}
async def main(url):
    got = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 90 and set(got) != want:
        try:
            await session(url, got, t0)
        except (OSError, websockets.ConnectionClosed, asyncio.TimeoutError):
            await asyncio.sleep(0.2)  # not up yet, or dropped: connect again, keep the counts
    print(json.dumps(got))
async def session(url, got, t0):
    ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None)
    subs, nxt = {}, 1
    async with ws:
        while time.monotonic() - t0 < 90 and set(got) != want:
            msg = await asyncio.wait_for(ws.recv(), 60)
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    new = []
                    for ch in m["channels"]:
                        if ch["topic"] in want and ch["topic"] not in subs.values():
                            subs[nxt] = ch["topic"]; new.append({"id": nxt, "channelId": ch["id"]}); nxt += 1
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif msg[0] == 1:
                sid = struct.unpack_from("<I", msg, 1)[0]
                if sid in subs:
                    got[subs[sid]] = got.get(subs[sid], 0) + 1
asyncio.run(main(sys.argv[1]))
"""


WATCH = r"""
import sys, time
from pathlib import Path
from omniservo.bus import Bus, BusConfig
folder = Path(sys.argv[1])
while not (folder / "bus.txt").exists():
    time.sleep(0.1)
endpoint, run = (folder / "bus.txt").read_text().split()
bus = Bus(BusConfig(run_id=run, mode="client", connect=(endpoint,)))
st = {"phase": "", "since": None}
def on_state(_t, m):
    st["phase"] = m.phase
def on_gt(_t, g):
    moving = st["phase"] == "step1" and abs(g.v_target) > 0.02
    if not moving:
        st["since"] = None
    elif st["since"] is None:
        st["since"] = time.monotonic()
    elif time.monotonic() - st["since"] > 0.3:
        print("moving", flush=True)
        st["since"] = float("inf")
bus.subscribe_messages("controller/state", on_state)
bus.subscribe_messages("sim/ground_truth", on_gt)
while True:
    time.sleep(1)
"""


def test_the_paper_scenario_reaches_its_goal_over_a_slow_lossy_link_and_strangers_are_refused(net):
    """Paper start, robot and station across the 20 ms ± 5 ms, 1 % loss link: the run reaches the goal;
    meanwhile peers without a certificate of the run (plain TCP, TLS without a certificate, certificates
    of another CA) cannot connect, read no camera frame, and none of their commands or restart requests
    reaches the robot's log; the operator's certificate reads the camera; the live view on the station
    serves the camera, odometry and controller channels; no key or certificate is in any file written."""
    from omniservo.certs import make_ca, make_host_cert, write_pair

    other = make_ca("another CA")
    write_pair(net.tmp, "oca", *other)
    write_pair(net.tmp, "evil", *make_host_cert(*other, "evil", ["10.61.3.2"]))
    net.start_relay()
    launch = net.launch("paper_section6", timeout=100)
    robot, rlines = net.run("robot", launch, "net-goal")
    station, slines = net.run("station", launch, "net-goal", "--viz", "--viz-port", "8799")
    try:
        _wait(lambda: any("live view" in ln for ln in slines), 120, "the live view line")
        viz = net.hosts.popen("station", [PY, "-c", VIZ, "ws://127.0.0.1:8799"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT)
        _wait(lambda: any(re.search(r"\] (rotate|step1|align|step2)", ln) for ln in slines), 150,
              "the servo to start")
        rogue = net.hosts.run("ops", [PY, "-c", ROGUE, "net-goal", str(net.certs), str(net.tmp)],
                              capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert rogue.returncode == 0, rogue.stderr[-2000:]
        attacks = json.loads(rogue.stdout.strip().splitlines()[-1])
        vout, verr = viz.communicate(timeout=120)
        assert vout.strip(), verr[-2000:]
        seen = json.loads(vout.strip().splitlines()[-1])
        sout = _finish(station, 200)
        rout = _finish(robot, 60)
    finally:
        for p in (station, robot):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
    assert station.returncode == 0, "\n".join(slines[-30:] + rlines[-10:])
    assert "result         done" in sout and "result         done" in rout, (sout, rout)
    for name in ("plain", "nocert", "otherca", "otherca_trusting"):
        assert attacks[name] == {"connected": False, "camera": 0}, attacks
    assert attacks["ops"]["camera"] > 0  # the same path with the run's certificate works
    assert all(seen.get(t, 0) > 0 for t in ("/camera/image", "/base/odom", "/controller/state")), seen
    rdir, sdir = net.tmp / "runs" / "net-goal" / "robot", net.tmp / "runs" / "net-goal" / "station"
    rlog, slog = read_log(rdir / "run.robot.mcap"), read_log(sdir / "run.mcap")
    assert not rlog.truncated and not slog.truncated
    gt = rlog.decoded("sim/ground_truth")
    assert math.hypot(gt[-1].x, gt[-1].y) <= 0.03 and abs(math.remainder(gt[-1].theta - math.pi / 2,
                                                                          2 * math.pi)) <= math.radians(1.5)
    for log in (rlog, slog):
        assert all(abs(c.u2 - 0.777) > 1e-9 for c in log.decoded("controller/cmd_vel"))
        assert log.topics.get("controller/restart", 0) == 0
    assert all(h.counter("restarts") == 0 for h in slog.decoded("heartbeat/controller"))
    _no_key_in_any_file(net, [net.tmp / "runs"])


def test_a_cut_link_stops_the_base_in_time_the_run_resumes_and_a_remote_stop_reaches_the_driver(net):
    """The link is cut for 2 s in step 1: the robot's base is at zero within cmd_timeout + one base
    period (measured on the robot's own log), the run resumes when the link is back, both logs are
    intact; then `omniservo stop` from the operator's namespace reaches the driver within 100 ms plus
    the link delay (and a margin for the machine's load)."""
    net.start_relay(seed=2)
    launch = net.launch("paper_section6", timeout=100)
    robot, rlines = net.run("robot", launch, "net-cut")
    station, slines = net.run("station", launch, "net-cut")
    stop_out = None
    watch = net.hosts.popen("robot", [PY, "-c", WATCH, str(net.tmp / "runs" / "net-cut" / "robot")],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        # on the robot's side: step 1 and the base driving (a phase change can pause it)
        got = []
        threading.Thread(target=lambda: got.append(watch.stdout.readline()), daemon=True).start()
        _wait(lambda: got, 150, "the robot driving in step 1")
        t_cut = net.relay_cmd("cut")
        time.sleep(2.0)
        t_back = net.relay_cmd("restore")
        time.sleep(3.0)  # commands flow again: the robot moves on
        t_stop = time.time_ns()
        stop = net.hosts.run("ops", [PY, "-m", "omniservo", "stop", "--config", str(launch), "--run-id",
                                     "net-cut", "--as", "ops", "--via", "station"],
                             capture_output=True, text=True, cwd=net.tmp, timeout=60)
        stop_out = stop.stdout + stop.stderr
        time.sleep(1.5)
        for p in (station, robot):
            p.send_signal(signal.SIGINT)
        _finish(station, 60)
        _finish(robot, 60)
    finally:
        for p in (station, robot):
            if p.poll() is None:
                p.kill()
    assert stop.returncode == 0, stop_out
    rdir, sdir = net.tmp / "runs" / "net-cut" / "robot", net.tmp / "runs" / "net-cut" / "station"
    rlog, slog = read_log(rdir / "run.robot.mcap"), read_log(sdir / "run.mcap")
    assert not rlog.truncated and not slog.truncated  # each side's log closed properly
    gt = rlog.decoded("sim/ground_truth")
    before = [g for g in gt if g.stamp <= t_cut]
    assert before and (before[-1].v_target != 0 or before[-1].w_target != 0), "not moving at the cut"
    zero = next(g for g in gt if g.stamp > t_cut and g.v_target == 0 and g.w_target == 0)
    assert (zero.stamp - t_cut) * 1e-9 <= CMD_TIMEOUT + BASE_PERIOD + MARGIN
    assert all(g.v_target == 0 and g.w_target == 0 for g in gt if zero.stamp <= g.stamp <= t_back)
    assert any(g.stamp > t_back and (g.v_target != 0 or g.w_target != 0) for g in gt), "no motion after"
    for log, topic in ((slog, "base/status"), (rlog, "controller/cmd_vel")):  # the other side's topics
        stamps = [m.stamp for m in log.decoded(topic)]
        assert min(stamps) < t_cut and max(stamps) > t_back, topic
    estops = [e for e in rlog.decoded("estop") if e.source == "omniservo stop"]
    assert estops and estops[0].engage and estops[0].stamp >= t_stop
    moving = [g for g in gt if g.stamp <= estops[0].stamp]
    assert moving[-1].v_target != 0 or moving[-1].w_target != 0, "not moving at the stop"
    first_zero = next(g for g in gt if g.stamp > estops[0].stamp and g.v_target == 0 and g.w_target == 0)
    assert (first_zero.stamp - estops[0].stamp) * 1e-9 <= 0.1 + DELAY + JITTER + MARGIN
    assert all(g.v_target == 0 and g.w_target == 0 for g in gt if g.stamp >= first_zero.stamp)
    assert any("E-STOP from omniservo stop" in m.text for m in rlog.decoded("log"))
    assert os.path.getsize(rdir / "driver.log") > 0
