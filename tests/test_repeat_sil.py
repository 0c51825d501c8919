"""Repeated goals in the same processes: the controller's restart request, the SIL base's teleport, and a
soak of two goals through every real process (``benchmarks/soak.py``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from waits import until

from omniservo import messages as M
from omniservo.launcher import Launcher, ProcSpec
from omniservo.recorder import read_log

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent


def test_the_controller_process_restarts_on_a_fresh_request_and_refuses_a_stale_one(tmp_path):
    with Launcher("restart-node", tmp_path, startup_timeout=60) as la:
        la.start(ProcSpec("controller", "omniservo.nodes.controller_node", ["--config", "robust"]))
        assert la.wait_running() is None
        assert until(lambda: la.counter("controller", "restarts", -1.0) == 0.0, 5.0)
        # a request from a replayed log or a late message: refused
        la.bus.send("controller/restart", M.ServoRestart, stamp=M.now_ns() - 5_000_000_000, source="test",
                    reason="old")
        la.bus.send("controller/restart", M.ServoRestart, stamp=M.now_ns() + 3_000_000_000, source="test",
                    reason="future")
        time.sleep(1.0)
        assert la.counter("controller", "restarts") == 0.0
        la.bus.send("controller/restart", M.ServoRestart, source="test", reason="go again")
        assert until(lambda: la.counter("controller", "restarts") == 1.0, 5.0)
        la.stop("end")
    text = (tmp_path / "controller.log").read_text()
    assert "restart from test (old) refused: stamped +5.0 s from now" in text
    assert "restart from test (future) refused: stamped -3.0 s from now" in text
    assert "restart from test (go again): phase start -> start (run 2)" in text


def test_the_sil_base_teleports_to_free_floor_only_and_refuses_stale_requests(tmp_path):
    link = tmp_path / "pioneer.tty"
    gts: list[M.GroundTruth] = []
    lock = threading.Lock()

    def on_gt(_t, m):
        with lock:
            gts.append(m)

    def last():
        with lock:
            return gts[-1] if gts else None

    with Launcher("teleport-node", tmp_path, startup_timeout=60) as la:
        la.bus.subscribe_messages("sim/ground_truth", on_gt)
        la.start(ProcSpec("simbase", "omniservo.nodes.simbase_node",
                          ["--scenario", "paper_section6", "--base", "pioneer", "--pioneer-link", str(link)]))
        assert la.wait_running() is None
        assert until(lambda: last() is not None, 5.0)
        g0 = last()
        assert (g0.x, g0.y) == pytest.approx((math.sqrt(2), math.sqrt(2)), abs=1e-6)
        la.bus.send("sim/teleport", M.SimTeleport, x=0.25, y=-2.0, theta=1.2, source="test", reason="next")
        assert until(lambda: math.hypot(last().x - 0.25, last().y + 2.0) < 1e-9, 5.0)
        assert last().theta == pytest.approx(1.2) and last().v == 0.0 and last().v_target == 0.0
        for x, y, stamp in ((100.0, 0.0, None),  # outside the room
                            (math.nan, 0.0, None),
                            (1.0, 1.0, M.now_ns() - 5_000_000_000)):  # replayed
            fields = {"stamp": stamp} if stamp is not None else {}
            la.bus.send("sim/teleport", M.SimTeleport, x=x, y=y, theta=0.0, source="test", **fields)
        time.sleep(1.0)
        assert (last().x, last().y) == pytest.approx((0.25, -2.0), abs=1e-9)  # still there
        assert la.counter("simbase", "teleports") == 1.0
        la.stop("end")
    text = (tmp_path / "simbase.log").read_text()
    assert "teleport from test (next): true pose now (+0.250, -2.000, +1.200); odometry unchanged" in text
    assert "to (+100.000, +0.000, +0.000) refused: not free floor at least 0.3 m" in text
    assert "refused: the pose is not finite" in text
    assert "to (+1.000, +1.000, +0.000) refused: stamped +5.0 s from now" in text


@pytest.mark.sil
def test_a_soak_of_two_goals_reaches_both_in_the_same_processes(tmp_path):
    out = tmp_path / "soak"
    js = tmp_path / "soak.json"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--goals", "2", "--minutes", "30",
           "--starts", "close_start,close_start", "--hold", "2", "--every", "5", "--warmup", "0",
           "--goal-timeout", "90", "--pos-tol", "0.05", "--out", str(out), "--json", str(js)]
    # 5 cm: in real time on a busy machine the vision skips half the frames and a goal can end 2 cm off;
    # the 2 cm / 1 degree accuracy is the lockstep campaigns' to prove, this test's point is the same
    # processes going to the goal twice
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    data = json.loads(js.read_text())
    goals = data["goals"]
    assert [g["start_name"] for g in goals] == ["close_start", "close_start"]
    assert all(g["done"] and g["reached"] for g in goals), goals
    assert goals[1]["start"] == pytest.approx([0.3, 0.4, math.pi / 2 + 0.4])
    assert data["summary"]["failure"] is None
    # one run: the same processes throughout (pids in the heartbeats), the controller restarted once
    log = read_log(out / "run.mcap")
    assert not log.truncated
    for node in ("camera", "vision", "controller", "driver", "recorder", "simbase"):
        assert len({m.pid for m in log.decoded(f"heartbeat/{node}")}) == 1, node
    assert [m.source for m in log.decoded("controller/restart")] == ["soak"]
    tps = log.decoded("sim/teleport")
    assert len(tps) == 1 and (tps[0].x, tps[0].y) == pytest.approx((0.3, 0.4))
    # the controller was done twice, with a new run in between
    phases = [m.phase for m in log.decoded("controller/state")]
    runs = "".join("d" if p == "done" else "-" for p in phases)
    assert runs.strip("-").count("d-") == 1, runs  # done ... then moving ... then done again
    # the robot really drove to the goal from the second start: after the teleport (logged when it was sent;
    # the base acts on it when its process next runs, later on a busy machine, within the soak's 2 s wait)
    # the ground truth stays at the first goal, then jumps to the second start
    gt = log.decoded("sim/ground_truth")
    after = [g for g in gt if g.stamp > tps[0].stamp]
    there = [i for i, g in enumerate(after) if math.hypot(g.x - 0.3, g.y - 0.4) < 0.01]
    assert there, "the teleport never showed in the ground truth"
    assert after[there[0]].stamp - tps[0].stamp < 2 * 10**9
    assert all(math.hypot(g.x, g.y) <= 0.05 for g in after[: there[0]])
    assert math.hypot(gt[-1].x, gt[-1].y) <= 0.05
    # the base reported nothing odd through the teleport: no stall, no motors disabled, no stop button at
    # any time ("no SIP for ..." is the link watchdog seeing the fake base's process starved on a loaded
    # machine, the safety layer doing its job, not something the teleport did)
    st = log.decoded("base/status")
    odd = [f for s in st for f in s.faults if "no SIP for" not in f]
    assert st and odd == []
    assert "goals: 2, reached 2 (5 cm, 1°)" in p.stdout  # --pos-tol reached the count
