"""Camera faults through the whole loop, in lockstep (deterministic, so the bounds are exact).

A frozen camera (frames repeated bit for bit), a black one and a stopped one, each for 1.5 s while the
robot drives: the vision gives no usable measurement, the controller's stale-measurement layer sends zero
within its measurement age (0.5 s) and a frame, and motion resumes once the pictures come back. (The
process-level faults — hung or killed processes, a cut bus — stay in real time: tests/test_faults_sil.py,
tests/test_sil.py.)
"""

from __future__ import annotations

import math

import pytest

from omniservo.lockstep.run import LockstepOptions, run_lockstep
from omniservo.lockstep.scheduler import SIM_EPOCH_NS
from omniservo.recorder import read_log
from robot_driver.safe_yaml import load_yaml

pytestmark = pytest.mark.slow

WINDOWS = {"freeze": (3.0, 4.5), "black": (6.5, 8.0), "drop": (10.0, 11.5)}  #: s of simulated time
AGE = 0.5  #: the controller's max_measurement_age (config/controller/robust.yaml)
FRAME = 1 / 15.0


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    import yaml

    from omniservo.paths import resolve_config

    d = tmp_path_factory.mktemp("lockstep_faults")
    doc = load_yaml(resolve_config("paper_section6", "scenarios"))
    doc["camera_faults"] = {"schedule": [{"kind": k, "start": a, "end": b} for k, (a, b) in WINDOWS.items()]}
    # the camera counts fault time from its first frame, at t = 0 of the run
    scen = d / "faulty.yaml"
    scen.write_text(yaml.safe_dump(doc, sort_keys=False))
    opts = LockstepOptions(scenario=str(scen), out_dir=str(d / "run"), timeout=13.0, report=False)
    summary = run_lockstep(opts)
    return summary, read_log(d / "run" / "run.mcap")


def _t(stamp: int) -> float:
    return (stamp - SIM_EPOCH_NS) * 1e-9


def test_the_robot_was_driving_when_each_fault_came(faulty_run):
    _, log = faulty_run
    states = log.decoded("controller/state")
    for kind, (a, _b) in WINDOWS.items():
        before = [s for s in states if a - 0.3 <= _t(s.stamp) < a]
        assert before and any(s.u1 != 0.0 or s.u2 != 0.0 for s in before), kind


@pytest.mark.parametrize("kind", sorted(WINDOWS))
def test_each_camera_fault_zeroes_the_command_in_time_and_motion_resumes(faulty_run, kind):
    _, log = faulty_run
    a, b = WINDOWS[kind]
    states = log.decoded("controller/state")
    during = [s for s in states if a <= _t(s.stamp) < b]
    zero = next((s for s in during if s.u1 == 0.0 and s.u2 == 0.0), None)
    assert zero is not None, f"{kind}: the controller never sent zero during the fault"
    assert _t(zero.stamp) - a <= AGE + 2 * FRAME + 0.1, kind
    # once zero, it stays zero until the pictures come back
    assert all(s.u1 == 0.0 and s.u2 == 0.0 for s in during if _t(s.stamp) >= _t(zero.stamp)), kind
    after = [s for s in states if b <= _t(s.stamp) < b + 2.0]
    assert any(s.u1 != 0.0 or s.u2 != 0.0 for s in after), f"{kind}: no motion after the fault"
    # the driver followed: zero on the wire while the controller said zero (its deceleration ramp)
    status = [m for m in log.decoded("base/status") if _t(zero.stamp) + 3.0 <= _t(m.stamp) < b]
    assert all(m.u1_sent == 0.0 and m.u2_sent == 0.0 for m in status), kind


def test_what_the_vision_made_of_each_fault(faulty_run):
    _, log = faulty_run
    meas = log.decoded("vision/measurement")
    frames = log.decoded("camera/image")

    def in_(kind, ts):
        a, b = WINDOWS[kind]
        return [x for x in ts if a + 0.2 <= _t(x.stamp) < b]

    # frozen: the frames keep coming, bit for bit the same, and give no measurement
    fz = in_("freeze", frames)
    assert len(fz) >= 15 and len({f.data for f in fz}) == 1
    assert not in_("freeze", meas)
    # black: the first black picture is measured, and lost; the next ones repeat it bit for bit while
    # the robot still moves, and count as a frozen camera
    a, b = WINDOWS["black"]
    black = [m for m in meas if a <= _t(m.stamp) < b]
    assert black and {m.quality for m in black} == {"lost"}
    # stopped: no frame at all
    assert not in_("drop", frames)


def test_the_run_still_ends_at_the_goal_side_of_the_start(faulty_run):
    s, log = faulty_run
    gt = log.decoded("sim/ground_truth")
    d0, d1 = math.hypot(gt[0].x, gt[0].y), math.hypot(gt[-1].x, gt[-1].y)
    assert d1 < d0  # the faults cost time, not the way (the run is cut at 13 s, before the goal)
    assert s["failure"] is None
