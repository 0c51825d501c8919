"""The in-process closed loop and the studies: the paper's facts, the robust mode's numbers, the command."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from controller.config import load_controller_config
from omniservo.study.sim import SimConfig, make_model, random_starts, run
from omniservo.study.studies import PAPER_START, PIONEER, paper_config, study_convergence


def _step1_end(r):
    ph = np.asarray(r.series["phase"])
    i = int(np.flatnonzero(ph == "step2")[0])
    return r.series["d"][i], r.series["t"][i]


def test_paper_facts_on_an_ideal_unicycle():
    """k1 0.4, k2 3, 17/19, d_hat0 4, q0 (sqrt2, sqrt2, pi/2): peak u1 13.7 m/s, step 1 ends 7.1 m away."""
    cfg = load_controller_config("paper")
    cfg = type(cfg)(**{**cfg.__dict__, "tau_v_deg": 0.05})
    sim = SimConfig(measurement="exact", meas_rate=500.0, latency=0.0, dt=0.002, t_max=25.0, record=True)
    r = run(PAPER_START, cfg, sim)
    d_end, _ = _step1_end(r)
    assert r.peak_u1 == pytest.approx(13.7, abs=0.1)
    assert d_end == pytest.approx(7.07, abs=0.05)
    y2 = np.abs(np.asarray(r.series["y2"]))
    t_zero = r.series["t"][int(np.flatnonzero(y2 < 1e-3)[0])]
    assert 0.8 < t_zero < 2.0  # finite time (terminal attractor)


def test_common_factor_saturation_keeps_the_path():
    """Pioneer limits change the speed along step 1's path, not the path: same end point of step 1."""
    base = load_controller_config("paper")
    base = type(base)(**{**base.__dict__, "tau_v_deg": 0.05})
    sim = SimConfig(measurement="exact", meas_rate=500.0, latency=0.0, dt=0.002, t_max=60.0, record=True)
    free = run(PAPER_START, base, sim)
    slow = run(PAPER_START, base.with_limits(PIONEER), sim)
    d_free, t_free = _step1_end(free)
    d_slow, t_slow = _step1_end(slow)
    assert max(abs(u) for u in slow.series["u1"]) <= 0.75 + 1e-9
    assert t_slow > t_free
    assert d_slow == pytest.approx(d_free, rel=0.01)


@pytest.mark.slow
def test_robust_mode_exact_outputs_meets_the_numbers():
    """60 starts 0.3-5 m, any heading, Pioneer limits, exact outputs."""
    cfg = load_controller_config("robust", limits=PIONEER)
    sim = SimConfig(measurement="exact")
    model = make_model(sim, 3)
    res = [run(s, cfg, sim, model=model) for s in random_starts(60, 11)]
    d0 = np.array([math.hypot(*r.start[:2]) for r in res])
    assert all(r.success for r in res)
    assert max(r.final_position_error_m for r in res) <= 0.01
    assert max(r.final_heading_error_rad for r in res) <= math.radians(0.5)
    assert max(r.max_distance_ratio for r in res) <= 3.0
    assert np.median([r.path_length_m for r in res] / d0) <= 2.0


def test_paper_mode_with_pioneer_limits_blows_up_for_some_starts():
    """The published law: some starts blow up (sin y1 reaches 0 before y2); robust mode: none."""
    sim = SimConfig(measurement="exact", t_max=40.0)
    model = make_model(sim, 3)
    starts = random_starts(30, 5)
    paper = [run(s, load_controller_config("paper", limits=PIONEER), sim, model=model) for s in starts[:30]]
    robust = [run(s, load_controller_config("robust", limits=PIONEER), sim, model=model) for s in starts[:10]]
    assert any(r.blew_up for r in paper)
    assert max(r.max_distance_ratio for r in paper) > 10.0
    assert not any(r.blew_up for r in robust)


@pytest.mark.slow
def test_robust_mode_through_the_vision_geometry():
    """30 landmarks, 0.5 px noise, through the camera model and the planar estimator (fixed seeds)."""
    recs, summ = study_convergence(12, seed=4, mode="robust", measurement="vision", progress=False)
    assert summ["starts"] == 12
    assert summ["success_rate"] == 1.0
    assert summ["max_distance_ratio"]["max"] <= 3.0
    assert summ["path_ratio"]["median"] <= 2.0
    assert summ["final_position_error_m"]["max"] <= 0.01
    assert summ["final_heading_error_deg"]["max"] <= 0.5
    assert all(not r["blew_up"] for r in recs)


def test_runs_are_deterministic_for_a_seed():
    cfg = load_controller_config("robust", limits=PIONEER)
    sim = SimConfig(measurement="vision", t_max=30.0)
    a = run((1.0, -2.0, 0.3), cfg, sim, seed=8).to_json()
    b = run((1.0, -2.0, 0.3), cfg, sim, seed=8).to_json()
    assert a == b


def test_paper_reference_config_is_the_papers():
    cfg = paper_config()
    assert (cfg.k1, cfg.k2, cfg.beta, cfg.gamma, cfg.d_hat0, cfg.limits) == (0.4, 3.0, 17, 19, 4.0, None)


def test_convergence_command_json_lines_and_map(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "omniservo", "study", "convergence", "--starts", "6", "--seed", "2",
         "--measurement", "exact", "--max-distance", "3", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    lines = [json.loads(x) for x in out.stdout.splitlines()]
    assert len(lines) == 7 and lines[-1]["summary"] is True
    for r in lines[:-1]:
        for key in ("start", "success", "final_position_error_m", "final_heading_error_rad", "time_s",
                    "path_length_m", "max_distance_ratio", "peak_u1", "peak_u2"):
            assert key in r
        assert len(r["start"]) == 3 and math.hypot(*r["start"][:2]) <= 3.0
    assert lines[-1]["starts"] == 6 and 0.0 <= lines[-1]["success_rate"] <= 1.0
    assert "6/6" in out.stderr or "/6" in out.stderr  # progress and table on stderr
    assert out.returncode == (0 if lines[-1]["success_rate"] == 1.0 else 1)
    assert (tmp_path / "convergence_robust.png").stat().st_size > 1000


@pytest.mark.slow
def test_paper_command_writes_the_figures(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "omniservo", "study", "paper", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120, check=True,
    )
    nums = json.loads(out.stdout)
    assert nums["paper"]["peak_u1_mps"] == pytest.approx(13.7, abs=0.1)
    assert nums["paper"]["d_end_step1_m"] == pytest.approx(7.07, abs=0.05)
    assert nums["robust"]["peak_u1_mps"] <= 0.75 + 1e-9
    assert nums["robust"]["final_position_error_m"] <= 0.01
    for name in ("paper_outputs", "paper_trajectory", "paper_inputs", "paper_s"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
