"""A run across machines: hosts are network namespaces this test makes (each with its own /dev/shm, as a
machine has), the link between them is the relay (sim_hw.tcp_relay) in a namespace of its own, the bus
is the routers' mutual TLS.

    robot 10.61.1.2 ── wan (the relay: 20 ms ± 5 ms one way, 1 % loss) ── 10.61.2.2 station ── 10.61.3.2 ops

Driver, fake base, camera, vision and a recorder on "robot"; controller and the main recorder on
"station" (with the live view); "ops" is an operator's laptop with a certificate of the run: it sends
`omniservo stop`, and it is where the attackers sit. The robot listens on 10.61.1.2; the station dials
it through the relay's address 10.61.2.1 (the launch file's address of the robot). The namespaces, the
certificates and the relay are made once for the module; each test is one run.

The goal run starts at (0.2, 0.2, π/2): the paper's Section VI start (√2, √2, π/2) brought in along
the same ray to 0.28 m from the goal, in the paper's hall (its goal image rendered once for the
module): every phase of the paper's law (rotate, step 1, align, step 2) in about half a minute on a
busy machine instead of one and more, because what it proves is the link, not the path (the path from
the paper's start is tests/test_sil.py's and benchmarks/link.py's). The stop run starts at the paper's
own start, whose step 1 is a long drive to stop.

These tests need root and iproute2 (CI has both; .ci/run installs iproute2 when `ip` is missing): without
them they fail with the reason, they do not skip. They wait for conditions (never a fixed sleep before an
assertion) with generous deadlines, and every time bound is the issue's, measured on the robot's side
(its own log and the fake base's ground truth, one clock for every namespace) with a margin for load.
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
import yaml
from waits import wait_for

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
START = (0.2, 0.2, math.pi / 2)
RECORDERS = "  recorder.robot: robot\n  recorder: station\n"  #: each side keeps its own log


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
        (tmp / "vision.yaml").write_text("pipeline:\n  min_inliers: 18\n")
        from omniservo.commands.run import render_goal

        render_goal("paper_section6", tmp / "goal")  # once, not on every host of every run
        self.relay = self.hosts.popen(
            "wan", [PY, "-m", "sim_hw.tcp_relay", "--listen", "10.61.2.1:7447", "--target", "10.61.1.2:7447",
                    "--delay", str(DELAY), "--jitter", str(JITTER), "--loss", str(LOSS), "--seed", "1"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
        assert self.relay.stdout.readline().startswith("relay listening")

    def launch(self, name: str, timeout=90, recorders=RECORDERS, start=START, bus="") -> Path:
        f = self.tmp / f"{name}.yaml"
        f.write_text(
            f"sim: paper_section6\nstart: {list(start)}\ngoal: goal\nvision: vision.yaml\n"
            f"cmd_timeout: {CMD_TIMEOUT}\ntimeout: {timeout}\nout: runs\n"
            "hosts:\n  robot: {address: 10.61.2.1, listen: 10.61.1.2}\n  station: 10.61.2.2\n"
            f"nodes:\n  driver: robot\n  camera: robot\n  vision: robot\n  controller: station\n{recorders}"
            f"bus:\n  certs: {self.certs}\n  wait: 120\n{bus}"
        )
        return f

    def relay_cmd(self, cmd: str) -> int:
        self.relay.stdin.write(cmd + "\n")
        self.relay.stdin.flush()
        word, ns = self.relay.stdout.readline().split()
        assert word == cmd
        return int(ns)

    def relay_stats(self) -> dict[str, float]:
        self.relay.stdin.write("stats\n")
        self.relay.stdin.flush()
        words = self.relay.stdout.readline().split()
        assert words[0] == "stats"
        return {k: float(v) for k, v in zip(words[1::2], words[2::2], strict=True)}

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

    def watch(self, run_id: str, phase: str = "") -> list[str]:
        """A client of the robot's router that says "moving" once the fake base has driven for 0.3 s (in
        ``phase`` when given) and "commanded" at the first velocity command with motion after an e-stop;
        the list fills with what it says."""
        p = self.hosts.popen("robot", [PY, "-c", WATCH, str(self.tmp / "runs" / run_id / "robot"), phase],
                             stdout=subprocess.PIPE, text=True, cwd=ROOT)
        got: list[str] = []
        threading.Thread(target=lambda: got.extend(x.strip() for x in iter(p.stdout.readline, "")),
                         daemon=True).start()
        return got

    def close(self):
        self.hosts.close()


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    n = Net(tmp_path_factory.mktemp("netns"))
    try:
        yield n
    finally:
        n.close()


def _finish(p: subprocess.Popen, timeout=120) -> str:
    """Wait for a run (SIGINT, as Ctrl-C, if it outlives ``timeout``) and return its stdout (the summary;
    stderr belongs to the reader thread)."""
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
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
import json, sys, threading, time, zenoh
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
def attack(name, a):
    s = raw(*a)
    n = [0]
    if s is None:
        out[name] = {"connected": False, "camera": 0}
        return
    s.declare_subscriber(f"omniservo/{run}/camera/**", lambda _s: n.__setitem__(0, n[0] + 1))
    for i in range(20):
        s.put(f"omniservo/{run}/controller/cmd_vel", cmd,
              attachment=M.envelope(i, M.now_ns(), "VelocityCommand"))
        rq = M.encode(M.ServoRestart(seq=i, stamp=M.now_ns(), source="rogue"))
        s.put(f"omniservo/{run}/controller/restart", rq, attachment=M.envelope(i, M.now_ns(), "ServoRestart"))
        time.sleep(0.05)
    out[name] = {"connected": bool(list(s.info.routers_zid())), "camera": n[0]}
    s.close()
ths = [threading.Thread(target=attack, args=item) for item in {
    "plain": ("tcp/10.61.2.2:7447",), "nocert": (ep, certs + "/ca.crt"),
    "otherca": (ep, tmp + "/oca.crt", tmp + "/evil.crt", tmp + "/evil.key"),
    "otherca_trusting": (ep, certs + "/ca.crt", tmp + "/evil.crt", tmp + "/evil.key")}.items()]
for t in ths:
    t.start()
for t in ths:
    t.join()
b = Bus(BusConfig(run_id=run, mode="client", connect=(ep,), tls=TlsFiles.in_dir(certs, "ops"),
                  connect_timeout=30))
n = [0]
b.subscribe("camera/image", lambda r: n.__setitem__(0, n[0] + 1))
t = time.monotonic()
while n[0] == 0 and time.monotonic() - t < 60:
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
    while time.monotonic() - t0 < 120 and set(got) != want:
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
        while time.monotonic() - t0 < 120 and set(got) != want:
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
folder, phase = Path(sys.argv[1]), sys.argv[2]
while not (folder / "bus.txt").exists():
    time.sleep(0.1)
endpoint, run = (folder / "bus.txt").read_text().split()
bus = Bus(BusConfig(run_id=run, mode="client", connect=(endpoint,)))
st = {"phase": "", "since": None, "estop": False, "said": False}
def on_state(_t, m):
    st["phase"] = m.phase
def on_estop(_t, m):
    st["estop"] = st["estop"] or m.engage
def on_cmd(_t, c):
    if st["estop"] and not st["said"] and (c.u1 != 0 or c.u2 != 0):
        print("commanded", flush=True)
        st["said"] = True
def on_gt(_t, g):
    moving = (not phase or st["phase"] == phase) and (abs(g.v_target) > 0.02 or abs(g.w_target) > 0.05)
    if not moving:
        st["since"] = None
    elif st["since"] is None:
        st["since"] = time.monotonic()
    elif time.monotonic() - st["since"] > 0.3:
        print("moving", flush=True)
        st["since"] = float("inf")
bus.subscribe_messages("controller/state", on_state)
bus.subscribe_messages("sim/ground_truth", on_gt)
bus.subscribe_messages("estop", on_estop)
bus.subscribe_messages("controller/cmd_vel", on_cmd)
while True:
    time.sleep(1)
"""


def test_the_paper_geometry_reaches_its_goal_over_a_slow_lossy_link_rides_out_a_cut_and_refuses_strangers(
        net):
    """Robot and station across the 20 ms ± 5 ms, 1 % loss link, from the near start of the paper's
    geometry. The link is cut for 2 s in step 1 while the base drives: the base is at zero within
    cmd_timeout + one base period (measured on the robot's own log) and stays there until the link is
    back, then the run resumes and reaches the goal; both logs are intact and hold the other side's
    topics from before and after the cut. Meanwhile peers without a certificate of the run (plain TCP,
    TLS without a certificate, certificates of another CA) cannot connect, read no camera frame, and
    none of their commands or restart requests reaches a log; the operator's certificate reads the
    camera; the live view on the station serves the camera, odometry and controller channels. No key or
    certificate is in any file written; both logs carry the launch file's vision settings; the station
    gets at most bus.frames camera frames a second, and they crossed the link."""
    from omniservo.certs import make_ca, make_host_cert, write_pair

    other = make_ca("another CA")
    write_pair(net.tmp, "oca", *other)
    write_pair(net.tmp, "evil", *make_host_cert(*other, "evil", ["10.61.3.2"]))
    launch = net.launch("goal", timeout=120, bus="  frames: 4\n")
    robot, rlines = net.run("robot", launch, "net-goal")
    station, slines = net.run("station", launch, "net-goal", "--viz", "--viz-port", "8799")
    said = net.watch("net-goal", phase="step1")
    try:
        wait_for(lambda: any("live view" in ln for ln in slines), 150, "the live view line", slines, rlines)
        viz = net.hosts.popen("station", [PY, "-c", VIZ, "ws://127.0.0.1:8799"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT)
        wait_for(lambda: any(re.search(r"\] (rotate|step1|align|step2)", ln) for ln in slines), 150,
              "the servo to start", slines, rlines)
        rogue = net.hosts.popen("ops", [PY, "-c", ROGUE, "net-goal", str(net.certs), str(net.tmp)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        wait_for(lambda: "moving" in said, 120, "the robot driving in step 1", slines, rlines)
        t_cut = net.relay_cmd("cut")
        time.sleep(2.0)  # the cut's length, not a wait for a condition
        t_back = net.relay_cmd("restore")
        rout_, rerr = rogue.communicate(timeout=150)
        assert rogue.returncode == 0, rerr[-2000:]
        attacks = json.loads(rout_.strip().splitlines()[-1])
        vout, verr = viz.communicate(timeout=150)
        assert vout.strip(), verr[-2000:]
        seen = json.loads(vout.strip().splitlines()[-1])
        sout = _finish(station, 200)
        rout = _finish(robot, 60)
        relayed = net.relay_stats()
    finally:
        for p in (station, robot):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
    assert station.returncode == 0, "\n".join(slines[-30:] + rlines[-10:])
    assert "result         done" in sout and "result         done" in rout, (sout, rout)
    rdir, sdir = net.tmp / "runs" / "net-goal" / "robot", net.tmp / "runs" / "net-goal" / "station"
    rlog, slog = read_log(rdir / "run.robot.mcap"), read_log(sdir / "run.mcap")
    assert not rlog.truncated and not slog.truncated
    gt = rlog.decoded("sim/ground_truth")
    # at the goal; the heading within 3 degrees: the last alignment turns on measurements that are a link's
    # round trip (and at 1 % loss now and then a retransmission, 0.2 s) old, and overshoots by that age
    # times its rate (2.0 degrees seen); the 1 degree accuracy is the lockstep campaigns' to prove
    assert math.hypot(gt[-1].x, gt[-1].y) <= 0.03 and abs(math.remainder(gt[-1].theta - math.pi / 2,
                                                                          2 * math.pi)) <= math.radians(3.0)
    # the cut: stopped in time, stayed stopped, moved again; each side logged the other before and after
    before = [g for g in gt if g.stamp <= t_cut]
    assert before and (before[-1].v_target != 0 or before[-1].w_target != 0), "not moving at the cut"
    zero = next(g for g in gt if g.stamp > t_cut and g.v_target == 0 and g.w_target == 0)
    assert (zero.stamp - t_cut) * 1e-9 <= CMD_TIMEOUT + BASE_PERIOD + MARGIN
    assert all(g.v_target == 0 and g.w_target == 0 for g in gt if zero.stamp <= g.stamp <= t_back)
    assert any(g.stamp > t_back and (g.v_target != 0 or g.w_target != 0) for g in gt), "no motion after"
    for log, topic in ((slog, "base/status"), (rlog, "controller/cmd_vel")):  # the other side's topics
        stamps = [m.stamp for m in log.decoded(topic)]
        assert min(stamps) < t_cut and max(stamps) > t_back, topic
    # the strangers
    for name in ("plain", "nocert", "otherca", "otherca_trusting"):
        assert attacks[name] == {"connected": False, "camera": 0}, attacks
    assert attacks["ops"]["camera"] > 0  # the same path with the run's certificate works
    assert all(seen.get(t, 0) > 0 for t in ("/camera/image", "/base/odom", "/controller/state")), seen
    for log in (rlog, slog):
        assert all(abs(c.u2 - 0.777) > 1e-9 for c in log.decoded("controller/cmd_vel"))
        assert log.topics.get("controller/restart", 0) == 0
        assert yaml.safe_load(log.attachments["vision.yaml"]) == {"min_inliers": 18}
    assert all(h.counter("restarts") == 0 for h in slog.decoded("heartbeat/controller"))
    # the station's log has the frames at bus.frames (4/s) at most, the robot's every one
    frames = [m.log_time for m in slog.messages if m.topic == "camera/image"]
    assert frames and len(frames) <= 4 * (frames[-1] - frames[0]) * 1e-9 + 2
    assert len(frames) < rlog.topics["camera/image"]
    # ... and they crossed the link, not the machine's shared memory (each host has its own /dev/shm)
    assert relayed["down"] >= sum(len(m.data) for m in slog.messages if m.topic == "camera/image")
    _no_key_in_any_file(net, [net.tmp / "runs"])


def test_a_remote_stop_from_a_third_host_reaches_the_driver_across_the_link(net):
    """`omniservo stop` from the operator's namespace, through the station's router and the delayed link,
    while the base drives in step 1 (from the paper's own start, whose step 1 is a long drive): the driver
    acts on the e-stop within 100 ms plus the link delay (and a margin for the machine's load) of the
    stop's stamp, the base is at zero within the same bound and stays there while the controller goes on
    commanding motion; measured on the robot's side (its log, the fake base's ground truth)."""
    launch = net.launch("stop", recorders="  recorder: robot\n",  # the station only commands
                        start=(math.sqrt(2), math.sqrt(2), math.pi / 2))
    robot, rlines = net.run("robot", launch, "net-stop")
    station, slines = net.run("station", launch, "net-stop")
    said = net.watch("net-stop", phase="step1")
    try:
        wait_for(lambda: "moving" in said, 150, "the robot driving in step 1", slines, rlines)
        t_moving = time.time_ns()
        stop = net.hosts.run("ops", [PY, "-m", "omniservo", "stop", "--config", str(launch), "--run-id",
                                     "net-stop", "--as", "ops", "--via", "station"],
                             capture_output=True, text=True, cwd=net.tmp, timeout=60)
        rdir = net.tmp / "runs" / "net-stop" / "robot"
        wait_for(lambda: "E-STOP from omniservo stop" in (rdir / "driver.log").read_text(), 30,
              "the driver's e-stop line", slines, rlines)
        wait_for(lambda: "commanded" in said, 30, "a command with motion after the e-stop (to refuse)",
              slines, rlines)
        for p in (station, robot):
            p.send_signal(signal.SIGINT)
        _finish(station, 60)
        _finish(robot, 60)
    finally:
        for p in (station, robot):
            if p.poll() is None:
                p.kill()
    assert stop.returncode == 0, stop.stdout + stop.stderr
    rlog = read_log(rdir / "run.mcap")
    assert not rlog.truncated
    gt = rlog.decoded("sim/ground_truth")
    estops = [e for e in rlog.decoded("estop") if e.source == "omniservo stop"]
    assert estops and estops[0].engage and estops[0].stamp >= t_moving
    t_stop = estops[0].stamp
    bound = 0.1 + DELAY + JITTER + MARGIN
    acted = [m for m in rlog.decoded("log") if m.node == "driver" and "E-STOP from omniservo stop" in m.text]
    assert acted and 0 <= (acted[0].stamp - t_stop) * 1e-9 <= bound
    assert any(g.v_target != 0 or g.w_target != 0 for g in gt if t_moving - 1e9 <= g.stamp <= t_moving)
    # from the driver's e-stop on: the base at zero within the bound (at once if a late measurement had
    # paused it), and there for good
    first_zero = next(g for g in gt if g.stamp > acted[0].stamp and g.v_target == 0 and g.w_target == 0)
    assert (first_zero.stamp - t_stop) * 1e-9 <= bound
    after = [g for g in gt if g.stamp >= first_zero.stamp]
    assert after and all(g.v_target == 0 and g.w_target == 0 for g in after)
    cmds = [m.decode() for m in rlog.topic("controller/cmd_vel") if m.log_time > first_zero.stamp]
    assert any(c.u1 != 0 or c.u2 != 0 for c in cmds), "the controller stopped commanding: nothing refused"
    assert os.path.getsize(rdir / "driver.log") > 0
