"""The obstacle scenarios in lockstep SIL (simulated clock: deterministic, seconds of CPU each), on both
bases: ``obstacle_box`` ends ``blocked`` before the box, ``obstacle_removed`` waits at the box and reaches
the goal once it is gone, ``obstacle_crossing`` is held back while the trolley crosses and goes on; never
a contact. The scenarios run as shipped except their frame rate (5 Hz instead of 15 Hz: a third of the
frames to render and match, the same outcome; docs/benchmarks.md has the 15 Hz runs) and, for the box, the
controller's ``blocked_timeout`` (3 s instead of 15 s).

Every run goes through ``omniservo sim --lockstep --base pioneer|mavlink``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from omniservo.recorder import read_log
from robot_driver.models import load_base_config
from sim_hw.scenario import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.sil]

ROOT = Path(__file__).resolve().parent.parent
FRAME_RATE = 5.0
BOX_Y0 = -0.55  #: m, the near face of obstacle_box's box (the robot drives along +y toward it)


def _scenario(name: str, tmp_path: Path) -> Path:
    """The shipped scenario at FRAME_RATE."""
    doc = yaml.safe_load((ROOT / "config" / "scenarios" / f"{name}.yaml").read_text())
    doc["frame_rate"] = FRAME_RATE
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def run(base: str, name: str, tmp_path: Path, *controller_set: str) -> tuple[dict, Path]:
    out = tmp_path / "run"
    scen = _scenario(name, tmp_path)
    args = ["--lockstep", "--base", base, "--scenario", str(scen), "--no-report", "--json", "--out", str(out)]
    for kv in controller_set:
        args += ["--controller-set", kv]
    p = subprocess.run([sys.executable, "-m", "omniservo", "sim", *args], capture_output=True, text=True,
                       cwd=tmp_path, timeout=900)
    assert p.returncode in (0, 1), p.stderr
    s = json.loads(p.stdout)
    assert p.returncode == (0 if s["reached"] else 1)
    assert s["failure"] is None, s["failure"]
    log = (out / "run.log").read_text()
    assert "contact" not in log, [ln for ln in log.splitlines() if "contact" in ln]
    return s, out


def guard_states(out: Path) -> list[tuple[float, str]]:
    """(s from the first guard state, state) of every guard/state message of the run's log."""
    gs = read_log(out / "run.mcap").decoded("guard/state")
    return [((m.stamp - gs[0].stamp) * 1e-9, m.state) for m in gs]


def held(states: list[tuple[float, str]], which=("stopped",)) -> float:
    """The longest time (s) the guard stayed in one of ``which`` after the first second (the ring's
    first cycle at start-up)."""
    best, since = 0.0, None
    for t, st in states:
        if st in which and t > 1.0:
            since = t if since is None else since
            best = max(best, t - since)
        else:
            since = None
    return best


BASES = [("pioneer", "pioneer3dx"), ("mavlink", "ardurover")]


@pytest.mark.parametrize("base, cfg", BASES)
def test_a_box_on_the_path_ends_blocked_before_it(tmp_path, base, cfg):
    s, out = run(base, "obstacle_box", tmp_path, "blocked_timeout=3")
    assert s["outcome"] == "blocked" and s["phase"] == "blocked" and not s["reached"]
    stop = load_base_config(cfg).sensors
    front = s["final_pose"][1] + stop.footprint.front  # facing +y
    assert BOX_Y0 - front >= stop.guard.stop_margin - 0.02, (front, BOX_Y0)
    assert BOX_Y0 - front < 0.5  # it drove up to the box
    states = guard_states(out)
    assert held(states) >= 3.0 - 0.1  # the controller's 3 s, to within one guard/state period


@pytest.mark.parametrize("base, cfg", BASES)
def test_a_box_removed_while_the_robot_waits_then_it_reaches_the_goal(tmp_path, base, cfg):
    s, out = run(base, "obstacle_removed", tmp_path)
    assert s["reached"] and s["outcome"] == "done", s
    assert s["final_position_error_m"] < 0.02
    states = guard_states(out)
    assert held(states) >= 1.5  # it waited at the box (removed at 14 s) ...
    removed = load_scenario(str(_scenario("obstacle_removed", tmp_path))).obstacles[0].remove
    last_stop = max(t for t, st in states if st == "stopped")
    assert last_stop <= removed + 0.5  # ... and went on once the box was gone
    assert states[-1][1] == "free"


@pytest.mark.parametrize("base, cfg", BASES)
def test_a_crossing_trolley_holds_the_robot_back_then_it_goes_on(tmp_path, base, cfg):
    s, out = run(base, "obstacle_crossing", tmp_path)
    assert s["reached"] and s["outcome"] == "done", s
    states = guard_states(out)
    assert held(states, ("slowing", "stopped")) >= 2.0  # held back while the trolley crossed
    assert states[-1][1] == "free"
