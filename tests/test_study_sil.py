"""``omniservo study sil``: campaigns of lockstep runs, on local processes and on a Dask cluster.

The runs here are a second or two of simulated time each (the point is the campaign's machinery, not
convergence, which tests/test_lockstep.py shows): every run "times out", and that is what is counted.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from omniservo.recorder import read_log
from omniservo.study import sil as S

pytestmark = pytest.mark.slow

TIMED_OUT = {"timeout", "stalled_phase"}  #: what a run cut short at 1 s is counted as
SHORT = S.CampaignSettings(starts=2, seed=4, min_distance=0.5, max_distance=1.0, timeout=1.0)


def _comparable(recs):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in sorted(recs, key=lambda r: r["index"])]


def test_starts_are_random_all_around_on_free_floor_and_the_same_for_a_seed():
    s = replace(SHORT, starts=40)
    a, b = S.campaign_starts(s), S.campaign_starts(s)
    assert a == b and len(a) == 40
    d = [math.hypot(x, y) for x, y, _ in a]
    assert min(d) >= 0.5 and max(d) <= 1.0
    headings = [th for _, _, th in a]
    assert max(headings) - min(headings) > 4.0  # any heading
    bearings = [math.atan2(y, x) for x, y, _ in a]
    assert max(bearings) - min(bearings) > 4.0  # all around the goal
    assert S.campaign_starts(replace(s, seed=5)) != a
    assert S.run_seed(4, 0) == S.run_seed(4, 0) != S.run_seed(4, 1)


def test_rotate_drive_rotate_is_the_trapezoid_sum_and_takes_the_quicker_direction():
    from robot_driver.base import Limits

    lim = Limits(max_v=0.5, max_w=1.0, max_acc_v=0.5, max_acc_w=2.0)
    # on the goal axis facing the goal's heading, 2 m behind it: drive forward, no turns
    t = S.rotate_drive_rotate_time((0.0, -2.0, math.pi / 2), lim)
    assert t == pytest.approx(2 * 0.5 / 0.5 + (2.0 - 0.5) / 0.5)  # 1 s of ramps + 3 s cruise
    # 2 m ahead facing away from the goal: backing up is quicker than two half turns
    assert S.rotate_drive_rotate_time((0.0, 2.0, math.pi / 2), lim) == pytest.approx(t)
    # short distances never reach the top speed: a triangle
    tri = S.rotate_drive_rotate_time((0.0, -0.1, math.pi / 2), lim)
    assert tri == pytest.approx(2 * math.sqrt(0.1 / 0.5))
    # at the goal position, turned by 90 degrees: only the turn (1 s of ramps, the rest at 1 rad/s)
    turn = S.rotate_drive_rotate_time((0.0, 0.0, 0.0), lim)
    assert turn == pytest.approx(2 * 1.0 / 2.0 + (math.pi / 2 - 0.5) / 1.0)


def test_failures_are_named_by_cause():
    base = {"reached": False, "failure": None, "outcome": "timeout", "phase": "step1", "sim_time_s": 120.0,
            "final_position_error_m": 0.5}
    tr = {"phases": [(0.1, "rotate", 2.0), (2.0, "step1", 2.0)], "qualities": [], "driver": []}
    assert S.classify({**base, "reached": True}, tr, 120) == "reached"
    assert S.classify({**base, "failure": {"process": "vision"}}, tr, 120) == "error"
    assert S.classify({**base, "outcome": "blocked"}, tr, 120) == "blocked"
    assert S.classify({**base, "phase": "done"}, tr, 120) == "not_reached"
    lost = {**tr, "qualities": [(119.0, "lost"), (119.5, "too_few_features"), (119.9, "good")]}
    assert S.classify(base, lost, 120) == "lost_features"
    away = {**tr, "phases": tr["phases"] + [(90.0, "step2", 0.3)]}
    assert S.classify({**base, "final_position_error_m": 0.6}, away, 120) == "wrong_sign_epipole"
    held = {**tr, "phases": tr["phases"] + [(90.0, "step2", 0.3)],
            "driver": [(119.0, "timeout"), (119.5, "timeout")]}
    assert S.classify({**base, "final_position_error_m": 0.3}, held, 120) == "safety_stop"
    assert S.classify(base, tr, 120) == "stalled_phase"
    moving = {**tr, "phases": tr["phases"] + [(100.0, "step2", 0.3)]}
    assert S.classify({**base, "final_position_error_m": 0.3}, moving, 120) == "timeout"


def test_a_broken_run_is_a_record_with_its_error_and_the_others_go_on(tmp_path):
    """A start inside a wall, and a run that hangs past its wall-clock limit: each is one record with a
    one-line error, counted as broken; neither raises out of the campaign."""
    s = replace(SHORT, keep_logs="none")
    wall = S.Task(0, 1, (50.0, 50.0, 0.0), s, str(tmp_path / "runs" / "0000"), str(tmp_path))
    r = S.run_task(wall)
    assert r["cause"] == "error" and "not free floor" in r["error"] and not r["reached"]
    assert r["rerun"].startswith("omniservo sim --lockstep") and "--start 50.0 50.0 0.0" in r["rerun"]
    hang = S.Task(1, 1, (0.0, -0.8, 1.0), replace(s, wall_limit=0.3), str(tmp_path / "runs" / "0001"),
                  str(tmp_path))
    r = S.run_task(hang)
    assert r["cause"] == "error" and "wall-clock limit of 0.3 s" in r["error"]
    assert not (tmp_path / "runs" / "0001").exists()  # keep_logs none: nothing left behind


def test_results_do_not_depend_on_the_executor_or_the_jobs(tmp_path):
    """The same campaign on one local process and on a Dask cluster of two workers gives the same records
    (each run depends only on its task)."""
    from dask.distributed import LocalCluster

    local = S.Campaign(replace(SHORT, jobs=1), tmp_path / "local")
    local.run()
    # an in-process cluster (a scheduler and a worker thread, the real comms): quick to start; the local
    # executor runs in spawned processes, so the two differ in everything but the task
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      dashboard_address=None) as cl:
        addr = cl.scheduler_address.replace("tcp://", "")
        dask = S.Campaign(replace(SHORT, executor=f"dask://{addr}"), tmp_path / "dask")
        dask.run()
    assert _comparable(local.records) == _comparable(dask.records)
    assert len(local.records) == 2 and all(r["cause"] in TIMED_OUT for r in local.records)
    assert all(r["frames_processed"] > 5 for r in local.records)


def _study(*args, cwd):
    return subprocess.run([sys.executable, "-m", "omniservo", "study", "sil", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=900)


def test_the_command_writes_the_campaign_and_a_failure_re_runs_exactly(tmp_path):
    out = tmp_path / "camp"
    r = _study("--starts", "2", "--seed", "4", "--min-distance", "0.5", "--max-distance", "1.0",
               "--timeout", "1.0", "--jobs", "2", "--keep-logs", "all", "--out", str(out), "--json",
               "--controller", "robust", "--controller-set", "k_t=0.9", "--timing", "vision_s=0.02",
               "--pos-tol", "0.03", "--heading-tol-deg", "2", "--scenario", "paper_section6",
               "--base", "mavlink", "--wall-limit", "600", cwd=tmp_path)
    assert r.returncode == 1, r.stderr  # every run timed out: not all reached
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    runs, summary = lines[:-1], lines[-1]
    assert len(runs) == 2 and summary["summary"] and summary["runs"] == 2 and summary["reached"] == 0
    assert sum(summary["causes"].values()) == 2 and set(summary["causes"]) <= TIMED_OUT
    assert "reached" in r.stderr and "2/2" in r.stderr  # the progress bar
    camp = json.loads((out / "campaign.json").read_text())
    st = camp["settings"]
    got = {k: st[k] for k in ("base", "controller_set", "timing", "pos_tol_m", "heading_tol_deg", "jobs",
                              "keep_logs", "wall_limit")}
    assert got == {"base": "mavlink", "controller_set": ["k_t=0.9"], "timing": ["vision_s=0.02"],
                   "pos_tol_m": 0.03, "heading_tol_deg": 2.0, "jobs": 2, "keep_logs": "all",
                   "wall_limit": 600.0}
    assert (out / "index.html").is_file() and (out / "campaign_outcome_map.png").is_file()
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert [x["index"] for x in recs] == [0, 1]
    rec = recs[0]
    assert (out / rec["log"]).is_file() and (out / rec["report"]).is_file()  # kept (all), a failure's report
    assert "--controller-set k_t=0.9" in rec["rerun"] and "--timing vision_s=0.02" in rec["rerun"]
    assert "--base mavlink" in rec["rerun"]
    assert read_log(out / rec["log"]).metadata["run"]["base"] == "mavlink"
    # the record's command repeats the run exactly
    cmd = rec["rerun"].split()[1:] + ["--json", "--no-report", "--out", str(tmp_path / "again")]
    again = subprocess.run([sys.executable, "-m", "omniservo", *cmd], capture_output=True, text=True,
                           cwd=tmp_path, timeout=600)
    s = json.loads(again.stdout)
    assert s["final_position_error_m"] == rec["final_position_error_m"]
    assert s["frames_processed"] == rec["frames_processed"]
    assert (tmp_path / "again" / "run.mcap").read_bytes() == (out / rec["log"]).read_bytes()


def test_bad_campaigns_are_refused_in_one_line(tmp_path, capsys):
    from omniservo.cli import main

    for args, msg in ((["--starts", "0"], "at least 1 start"),
                      (["--scenario", "no_such_scenario"], "no_such_scenario"),
                      (["--min-distance", "2", "--max-distance", "1"], "min <= max"),
                      (["--executor", "dask://127.0.0.1:1"], "cannot reach the Dask scheduler"),
                      (["--executor", "ray://x"], "expected local or dask"),
                      (["--timing", "nope=1"], "unknown"),
                      (["--min-distance", "40", "--max-distance", "50"], "no free floor")):
        rc = main(["study", "sil", *args, "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err
        assert rc == 2, (args, err)
        last = err.strip().splitlines()[-1]
        assert msg in last and "Traceback" not in err, (args, err)
    assert not (tmp_path / "bad" / "runs").exists()


def _children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return {int(x) for x in out.split()}


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    st = Path(f"/proc/{pid}/stat")
    return not (st.exists() and st.read_text().split(") ")[-1].startswith("Z"))


def test_sigterm_stops_the_campaign_and_its_workers_and_keeps_what_ended(tmp_path):
    """SIGTERM (a job scheduler's stop, `kill`) to a campaign on two local jobs: it says how many runs
    ended and exits 130 at once, without waiting for the runs under way, and no worker runs on alone."""
    p = subprocess.Popen([sys.executable, "-m", "omniservo", "study", "sil", "--starts", "20", "--seed", "4",
                          "--min-distance", "0.5", "--max-distance", "1.0", "--timeout", "60", "--jobs", "2",
                          "--out", str(tmp_path / "camp")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=tmp_path)
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2:
        workers = {c for c in _children(p.pid) if "spawn_main" in _cmdline(c)}
        time.sleep(0.2)
    assert len(workers) >= 2, "the campaign never started its workers"
    time.sleep(2.0)  # the workers are inside their first runs (60 s of simulated time each)
    p.terminate()
    _out, err = p.communicate(timeout=20)
    assert p.returncode == 130, err
    assert "interrupted after" in err and "runs.jsonl" in err
    end = time.monotonic() + 10
    while time.monotonic() < end and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a worker ran on after the campaign ended"
