"""The most important bounds of the fault campaign (``benchmarks/faults.py``), in SIL with the real
processes: a hung controller (the command stream stops) → zero within the driver's 0.5 s command
timeout; a hung driver → the base's own 2 s watchdog stops it, not earlier; the driver cut off the bus for 1 s
→ zero within the command timeout, and the run goes on to the goal; the bus peer every node dials (the
launcher's session) restarted → the nodes keep talking to each other, nothing stops, nobody is
reported dead; a bumper hit → the guard's latch holds the robot after the bumper is released, until
``omniservo stop --clear``; in every run no velocity above the base's limits and no other process
failing. (Killed controller and driver: ``test_sil``; camera faults, whose bounds are the vision's and
the controller's logic, not real time: ``test_lockstep_faults``.)"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.faults import FAULTS, FaultRun, base_limits, measure  # noqa: E402
from omniservo.recorder import read_log  # noqa: E402
from omniservo.sil import SilOptions  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.sil]

MARGIN = 0.3  #: s, for a loaded machine


def run(name: str, tmp_path: Path, to_goal: bool = False, start=None) -> tuple[FaultRun, dict]:
    f = FAULTS[name]
    opts = SilOptions(base=f.base, out_dir=str(tmp_path), report=False, timeout=80.0, start=start)
    r = FaultRun(opts, f, after=4.0)
    r.to_goal = to_goal
    summary = r.run()
    res = measure(r, summary, base_limits(f.base))
    res["summary"] = summary
    assert res["error"] == "", res["error"]
    assert res["moving"], "the robot was not moving when the fault came"
    assert res["limits_ok"], (res["max_u1_sent"], res["max_u2_sent"], res["max_true_v"])
    assert res["others"] == [], res["others"]
    assert res["log_intact"], res["log_error"]
    return r, res


def test_a_hung_controller_means_zero_within_the_command_timeout(tmp_path):
    _, res = run("controller hung (SIGSTOP)", tmp_path)
    assert res["zero_cmd_s"] is not None and res["zero_cmd_s"] <= 0.5 + 0.1 + MARGIN
    assert res["stopped_s"] is not None  # and the wheels then come to rest (deceleration limited)


def test_a_hung_driver_leaves_the_base_watchdog_to_stop_the_robot(tmp_path):
    _, res = run("driver hung (SIGSTOP)", tmp_path)
    assert res["zero_cmd_s"] is not None and 2.0 - 0.5 <= res["zero_cmd_s"] <= 2.0 + 0.1 + MARGIN + 0.2


def test_a_driver_cut_off_the_bus_stops_the_base_and_the_run_goes_on_to_the_goal(tmp_path):
    """The driver's only link to the bus (a TCP relay) is cut for 1 s: no command can reach it, so its
    0.5 s command timeout zeroes the drives; the link comes back by itself, commands flow again, the
    launcher never takes the driver for dead, and the robot ends at the goal."""
    # from 0.5 m: the point is the cut and the recovery, not the length of the way
    r, res = run("bus peer restarted (driver link cut 1 s)", tmp_path, to_goal=True, start=(0.3, 0.4, 2.0))
    assert r.relay is not None and r.relay.accepted >= 2  # the driver did dial it again
    assert res["zero_cmd_s"] is not None and res["zero_cmd_s"] <= 0.5 + 0.1 + MARGIN
    assert res["summary"]["failure"] is None, res["summary"]["failure"]
    assert res["rejoin_s"] is not None
    t_back = res["fault_ns"] + int(1.0e9)
    assert any(s[0] > t_back and (s[3] != 0.0 or s[4] != 0.0) for s in r.samples), "no motion after"
    # at the goal: 10 cm, not the 2 cm of `recovered`: in real time on a busy machine the late measurements
    # can end step 1 a few degrees off the axis (seen once: done 6.8 cm off); the accuracy is the lockstep
    # campaigns' to prove, this test's the cut and the recovery
    assert res["outcome"] == "done" and res["final_error_m"] <= 0.10, (
        res["final_error_m"], res["final_heading_deg"], res["outcome"])
    log = read_log(tmp_path / "run.mcap")
    status = log.decoded("base/status")
    assert status[0].stamp < res["fault_ns"] < status[-1].stamp  # the driver's topics on both sides


def test_a_restarted_bus_peer_stops_nothing_and_nobody_is_reported_dead(tmp_path):
    """The launcher's session, the peer every node dials, is closed for 1 s and opened again on the same
    endpoint: the nodes (meshed by gossip) go on talking to each other, so the driver gets its commands
    all along and never times out; the nodes dial the launcher again by themselves and the launcher,
    which does not count its own gap, reports no process silent."""
    r, res = run("bus peer restarted (launcher 1 s)", tmp_path)
    assert res["summary"]["failure"] is None, res["summary"]["failure"]
    assert r.bus_down_s is not None and r.bus_down_s >= 1.0
    assert res["rejoin_s"] is not None  # every process heard again on the reopened session
    t0, t1 = res["fault_ns"], res["fault_ns"] + int(r.bus_down_s * 1e9)
    log = read_log(tmp_path / "run.mcap")
    during = [m for m in log.decoded("base/status") if t0 <= m.stamp <= t1]
    assert len(during) >= 5, "the recorder lost the others' traffic while the launcher was away"
    got = [m.counter("commands_received") for m in log.decoded("heartbeat/driver") if t0 <= m.stamp <= t1]
    assert len(got) >= 3 and got[-1] > got[0], "no command reached the driver while the launcher was away"
    assert any("bus session restarted" in m.text for m in log.decoded("log"))


def test_a_bumper_hit_latches_until_cleared_then_the_robot_moves_again(tmp_path):
    """The fake Pioneer's bumper pressed for 0.3 s while the robot servos: the guard latches, the drives
    are commanded to zero within the next SIP and loop step, and stay at zero after the bumper is released
    (the controller still asking for motion), until the campaign sends ``omniservo stop --clear``; then
    the robot moves on."""
    f = FAULTS["bumper pressed 0.3 s (latched; cleared after 3 s)"]
    # the fake times its own events from its start: 5 s leaves room for a slow start-up
    r = FaultRun(SilOptions(base=f.base, out_dir=str(tmp_path), report=False, timeout=80.0), f, delay=5.0,
                 after=5.0)
    summary = r.run()
    res = measure(r, summary, base_limits(f.base))
    assert res["error"] == "", res["error"]
    assert res["limits_ok"] and res["others"] == [] and res["log_intact"], res
    assert res["zero_cmd_s"] is not None and res["zero_cmd_s"] <= 0.1 + 0.1 + MARGIN
    assert r.cleared_ns is not None and "guard clear sent" in r.clear_output
    assert res["latched"] is True  # zero from the hit until the clear, motion after it
    log = read_log(tmp_path / "run.mcap")
    states = [m.state for m in log.decoded("guard/state") if res["fault_ns"] <= m.stamp < r.cleared_ns]
    assert "latched" in states  # from the SIP that carried the bumper bits until the clear: latched only
    assert set(states[states.index("latched"):]) == {"latched"}
    asked = [m for m in log.decoded("guard/state") if m.state == "latched" and (m.u1_in or m.u2_in)]
    assert asked, "the controller never asked for motion while latched: the latch was not tested"
    lines = [m.text for m in log.decoded("log")]
    assert any("guard latch cleared by omniservo stop --clear" in t for t in lines)
