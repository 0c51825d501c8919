"""Lockstep SIL runs: the whole loop through rendered images on a simulated clock, in one process.

The same components as the live processes (renderer, vision pipeline, controller, driver loop with the
ARCOS codec, the fake Pioneer's own parser and world) under one simulated clock: deterministic (the same
bytes in the log on every run), with logs that read like a live run's.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from omniservo import messages as M
from omniservo.lockstep.run import LockstepOptions, LockstepRun, Timing, run_lockstep
from omniservo.lockstep.scheduler import SIM_EPOCH_NS
from omniservo.recorder import read_log

pytestmark = pytest.mark.slow

CLOSE = (0.3, 0.4, math.pi / 2 + 0.4)  #: close_start's pose: a short run that still goes through every phase


def _opts(out: Path, **kw) -> LockstepOptions:
    kw.setdefault("start", CLOSE)
    kw.setdefault("report", False)
    return LockstepOptions(out_dir=str(out), **kw)


@pytest.fixture(scope="module")
def close_run(tmp_path_factory):
    """One whole lockstep run from a close start to the goal, with its report."""
    out = tmp_path_factory.mktemp("lockstep") / "run"
    summary = run_lockstep(_opts(out, report=True, timeout=60.0))
    return out, summary


def test_a_lockstep_run_reaches_the_goal_and_says_its_clock_is_simulated(close_run):
    out, s = close_run
    assert s["reached"], s["outcome"]
    assert s["final_position_error_m"] <= 0.02 and s["final_heading_error_deg"] <= 1.0
    assert s["clock"] == "simulated" and s["phase"] == "done"
    assert s["frames_processed"] > 50 and s["commands_sent"] > 50
    assert s["frames_dropped"] == 0  # the modelled vision time (13 ms) is well inside the frame period
    assert s["standstill_s"] is not None  # the log goes on until the robot stands still
    assert json.loads((out / "summary.json").read_text())["reached"] is True


def test_its_log_reads_like_a_live_log_with_simulated_stamps(close_run):
    out, s = close_run
    log = read_log(out / "run.mcap")
    meta = log.metadata["run"]
    assert meta["clock"] == "simulated" and int(meta["sim_epoch_ns"]) == SIM_EPOCH_NS
    assert json.loads(meta["timing"]) == Timing().to_dict()
    for topic in ("camera/image", "vision/measurement", "controller/cmd_vel", "controller/state", "base/odom",
                  "base/status", "sim/ground_truth", "log", "guard/state"):
        assert topic in log.topics, topic
    assert {"scenario.yaml", "camera.yaml", "controller.yaml", "base.yaml", "goal.png", "run.yaml",
            "vision.yaml"} <= set(log.attachments)
    stamps = [m.stamp for m in log.messages]
    assert SIM_EPOCH_NS <= min(stamps) and max(stamps) < SIM_EPOCH_NS + 120 * 10**9
    # log time = arrival time on the simulated bus: never before the stamp of what it carries
    carried = [m for m in log.messages if m.topic in ("camera/image", "vision/measurement")]
    assert all(m.log_time >= m.stamp for m in carried)
    # the modelled latency, frame exposure to measurement out: camera + bus + vision
    t = Timing()
    lat = [m.latency_s for m in log.decoded("vision/measurement")]
    model = t.camera_delay_s + t.bus_latency_s + t.vision_s
    assert lat and all(v == pytest.approx(model, abs=1e-9) for v in lat)
    # the driver wrote the ARCOS bytes the fake parsed: the odometry moved and ended at the goal's
    odom = log.decoded("base/odom")
    assert math.hypot(odom[-1].x - odom[0].x, odom[-1].y - odom[0].y) > 0.3


def test_report_and_an_exact_vision_rerun_work_on_a_lockstep_log(close_run):
    from omniservo.replay import rerun_vision

    out, s = close_run
    page = Path(s["report"])
    assert page.is_file() and "simulated (lockstep)" in page.read_text()
    r = rerun_vision(read_log(out / "run.mcap"))
    assert r.frames == s["frames_processed"]
    assert r.identical == r.compared == s["frames_processed"]


def test_two_runs_give_byte_identical_logs(tmp_path):
    """The same scenario, start, settings and seed give the same log, byte for byte (a wall-clock read,
    an unseeded random draw or a thread anywhere in the loop would make them differ)."""
    a = run_lockstep(_opts(tmp_path / "a", timeout=2.5, seed=5))
    b = run_lockstep(_opts(tmp_path / "b", timeout=2.5, seed=5))
    assert b["frames_processed"] == a["frames_processed"]
    da, db = (tmp_path / "a" / "run.mcap").read_bytes(), (tmp_path / "b" / "run.mcap").read_bytes()
    assert a["frames_processed"] > 20
    assert da == db
    c = run_lockstep(_opts(tmp_path / "c", timeout=2.5, seed=6))  # another seed: other noise
    assert (tmp_path / "c" / "run.mcap").read_bytes() != da
    assert c["run_id"] != a["run_id"]


def test_the_mavlink_base_runs_in_lockstep_too_and_as_deterministically(tmp_path):
    """The MAVLink driver and the fake rover (its own MAVLink logic) on a simulated datagram link: the
    vehicle boots, arms in GUIDED, takes setpoints; two runs give the same bytes."""
    a = run_lockstep(_opts(tmp_path / "a", base="mavlink", timeout=3.0, seed=2))
    run_lockstep(_opts(tmp_path / "b", base="mavlink", timeout=3.0, seed=2))
    da = (tmp_path / "a" / "run.mcap").read_bytes()
    assert da == (tmp_path / "b" / "run.mcap").read_bytes()
    assert a["base"] == "mavlink" and a["commands_sent"] > 20
    log = read_log(tmp_path / "a" / "run.mcap")
    st = log.decoded("base/status")
    assert {m.protocol for m in st} == {"mavlink"}
    assert any(m.mode == "GUIDED" and m.motors_enabled for m in st)
    gt = log.decoded("sim/ground_truth")
    assert max(abs(m.w) for m in gt) > 0.1  # the rover turned on the driver's setpoints


def test_a_crashed_component_is_the_runs_failure_and_the_log_survives(tmp_path, monkeypatch):
    """An exception in a simulated process ends the run as that process's failure (like a process that
    died), the driver still stops the base, and the log is complete."""
    from omniservo.nodes import controller_node

    calls = {"n": 0}
    real = controller_node.ControllerCore.step

    def broken(self, now, meas, asked):
        calls["n"] += 1
        if calls["n"] == 20:
            raise RuntimeError("controller bug")
        return real(self, now, meas, asked)

    monkeypatch.setattr(controller_node.ControllerCore, "step", broken)
    s = run_lockstep(_opts(tmp_path / "x", timeout=10.0))
    assert not s["reached"]
    assert s["failure"]["process"] == "controller" and "controller bug" in s["failure"]["reason"]
    log = read_log(tmp_path / "x" / "run.mcap")
    assert not log.truncated
    gt = log.decoded("sim/ground_truth")
    assert abs(gt[-1].v) < 1e-3 and abs(gt[-1].w) < 1e-3  # the log goes on until the robot stands still
    assert s["standstill_s"] is not None


def test_timing_overrides_and_their_errors():
    t = Timing.from_overrides(["vision_s=cpu", "serial_baud=9600", "camera_delay_s=0.02"])
    assert t.vision_s is None and t.serial_baud == 9600 and t.camera_delay_s == 0.02
    for bad, msg in ((["nope=1"], "unknown"), (["vision_s"], "KEY=VALUE"), (["bus_latency_s=-1"], ">= 0"),
                     (["driver_period_s=0"], "> 0"), (["serial_baud=9.5"], "whole number"),
                     (["camera_delay_s=.nan"], "finite")):
        with pytest.raises(ValueError, match=msg):
            Timing.from_overrides(bad)


def _sim(*args, cwd):
    return subprocess.run([sys.executable, "-m", "omniservo", "sim", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_omniservo_sim_lockstep_passes_its_options_on(tmp_path):
    """--lockstep, --seed and --timing reach the run: the summary says so, and the modelled vision time
    is the measurement latency in the log."""
    r = _sim("--lockstep", "--seed", "3", "--timing", "vision_s=0.03", "--start", *map(str, CLOSE),
             "--timeout", "2", "--no-report", "--json", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert r.returncode == 1, r.stderr  # 2 s is not enough to reach the goal: "not reached" is exit 1
    s = json.loads(r.stdout)
    assert s["clock"] == "simulated" and s["seed"] == 3 and s["timing"]["vision_s"] == 0.03
    assert "lockstep" in r.stderr
    lat = {round(m.latency_s, 6) for m in read_log(tmp_path / "r" / "run.mcap").decoded("vision/measurement")}
    assert lat == {round(0.012 + 0.0005 + 0.03, 6)}


def test_omniservo_sim_lockstep_refuses_what_it_cannot_do(tmp_path):
    for args, msg in ((["--lockstep", "--viz"], "--viz"), (["--seed", "1"], "--seed is for --lockstep"),
                      (["--timing", "vision_s=1"], "--timing is for --lockstep"),
                      (["--lockstep", "--timing", "frames=2"], "unknown"),
                      (["--lockstep", "--start", "9", "9", "0"], "not free floor")):
        r = _sim(*args, "--no-report", "--out", str(tmp_path / "bad"), cwd=tmp_path)
        assert r.returncode == 2, (args, r.stderr)
        assert msg in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


def test_the_run_id_is_the_same_for_the_same_run(tmp_path):
    a = LockstepRun(_opts(tmp_path / "a", seed=1))
    b = LockstepRun(_opts(tmp_path / "b", seed=1))
    c = LockstepRun(_opts(tmp_path / "c", seed=2))
    assert a.run_id == b.run_id != c.run_id
    assert M.TOPICS  # the message table is importable alongside (the run id goes in every log record)
