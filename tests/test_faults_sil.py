"""The most important bounds of the fault campaign (``benchmarks/faults.py``), in SIL with the real
processes: a hung controller (the command stream stops) → zero within the driver's 0.5 s command
timeout; a hung driver → the base's own 2 s watchdog stops it, not earlier; a stopped camera → zero
within the measurement age, and motion resumes when frames come back; in every run no velocity above the
base's limits and no other process failing. (Killed controller and driver: ``test_sil``.)"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.faults import FAULTS, FaultRun, base_limits, measure  # noqa: E402
from omniservo.sil import SilOptions  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.sil]

MARGIN = 0.3  #: s, for a loaded machine


def run(name: str, tmp_path: Path) -> tuple[FaultRun, dict]:
    f = FAULTS[name]
    r = FaultRun(SilOptions(base=f.base, out_dir=str(tmp_path), report=False), f, after=4.0)
    summary = r.run()
    res = measure(r, summary, base_limits(f.base))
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


def test_a_stopped_camera_means_zero_and_motion_resumes_when_frames_return(tmp_path):
    r, res = run("camera stopped 2 s", tmp_path)
    # the controller's stale-measurement layer: zero within the measurement age (0.5 s) plus a frame;
    # the driver then brings the drives to zero at the base's deceleration limit
    assert res["ctrl_zero_s"] is not None and res["ctrl_zero_s"] <= 0.5 + 0.1 + MARGIN
    assert res["zero_cmd_s"] is not None and res["zero_cmd_s"] <= res["ctrl_zero_s"] + 0.75 / 0.3 + MARGIN
    t_end = res["fault_ns"] + int(2.0e9)
    resumed = [s for s in r.samples if s[0] > t_end and (s[3] != 0.0 or s[4] != 0.0)]
    assert resumed, "no motion after the camera came back"
    assert (resumed[0][0] - t_end) * 1e-9 < 2.0


def test_a_frozen_camera_is_not_taken_for_a_live_one(tmp_path):
    """Frames repeated bit for bit (a frozen camera or driver) give no measurement, so the controller's
    staleness check stops the robot instead of steering on an old picture; motion resumes after."""
    r, res = run("camera frozen 2 s", tmp_path)
    assert res["ctrl_zero_s"] is not None and res["ctrl_zero_s"] <= 0.5 + 0.1 + MARGIN
    t_end = res["fault_ns"] + int(2.0e9)
    assert any(s[0] > t_end and (s[3] != 0.0 or s[4] != 0.0) for s in r.samples)
