"""Report pages: the run page's facts table (each value once, reached against which tolerances, wall or
simulated clock), its topic table, and the campaign page (summary numbers, outcome map, error histograms,
failures with links and rerun commands) with the terminal table the campaign runner prints."""

from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

import pytest
import yaml

from omniservo import messages as M
from omniservo.recorder import McapLogWriter, read_log
from omniservo.report import (
    CampaignError,
    campaign_summary,
    format_campaign_summary,
    load_campaign,
    make_campaign_report,
    make_report,
    phase_times,
    run_facts,
    topic_table,
)

T0 = 1_800_000_000_000_000_000
PNG = b"\x89PNG\r\n\x1a\n"

# ----------------------------------------------------------------------------------------------------
# the run page


def _rows(facts) -> dict[str, str]:
    out = {}
    for _section, rows in facts:
        for k, v in rows:
            assert k not in out, f"{k} twice"
            out[k] = v
    return out


def _write_log(
    path: Path, clock: str | None = None, run_yaml: dict | None = None, final=(0.03, 0.0), gt: bool = True
) -> Path:
    """A small log as a run writes it: controller states through the phases, ground truth ending at
    ``final`` (x, y) facing the goal's way, heartbeats with counters, optional run.yaml and clock."""
    w = McapLogWriter(path)
    meta = {"run_id": "r1", "scenario": "paper_section6", "base": "pioneer", "start": "[1.0, 2.0, 1.5]"}
    if clock is not None:
        meta["clock"] = clock
    w.metadata("run", meta)
    if run_yaml is not None:
        w.attach("run.yaml", yaml.safe_dump(run_yaml).encode(), "application/yaml")
    phases = ["start"] * 2 + ["rotate"] * 10 + ["step1"] * 20 + ["step2"] * 10 + ["done"] * 3
    for i, ph in enumerate(phases):  # 10 Hz
        t = T0 + i * 100_000_000
        m = M.ControllerState(stamp=t, seq=i, phase=ph, u1=0.0 if ph in ("start", "done") else 0.1)
        w.write("controller/state", M.encode(m), "ControllerState", i, t, t)
    for i in range(50 if gt else 0):  # 20 Hz
        t = T0 + i * 50_000_000
        f = (i + 1) / 50
        g = M.GroundTruth(stamp=t, seq=i, x=1.0 + (final[0] - 1.0) * f, y=2.0 + (final[1] - 2.0) * f,
                          theta=math.pi / 2 + math.radians(0.5))
        w.write("sim/ground_truth", M.encode(g), "GroundTruth", i, t, t)
    for i, t in enumerate((T0, T0 + 4_000_000_000)):
        h = M.Heartbeat(stamp=t, seq=i, node="vision", counters=("frames_processed", "frames_dropped"),
                        values=(40.0 + i, 7.0 + i))
        w.write("heartbeat/vision", M.encode(h), "Heartbeat", i, t, t)
    w.close()
    return path


def test_phase_times_sum_each_phase_and_count_its_entries():
    seq = [(0, "start"), (1, "rotate"), (3, "step1"), (4, "rotate"), (4.5, "done")]
    st = [M.ControllerState(stamp=T0 + int(t * 1e9), seq=i, phase=p) for i, (t, p) in enumerate(seq)]
    assert phase_times(st) == [("start", 1.0, 1), ("rotate", 2.5, 2), ("step1", 1.0, 1), ("done", 0.0, 1)]


def test_without_a_summary_the_result_is_computed_with_the_logs_tolerances(tmp_path):
    """3 cm from the goal, 0.5° off: reached within the log's 5 cm, not within the SIL's 2 cm default."""
    log = read_log(_write_log(tmp_path / "a.mcap", run_yaml={"pos_tol_m": 0.05, "heading_tol_deg": 1.0,
                                                              "controller": "robust.yaml"}))
    r = _rows(run_facts(log))
    assert r["result"].startswith("REACHED")
    assert "tolerances from the log" in r["decided by"]
    assert r["tolerances"].startswith("position 5.00 cm, heading 1.00°")
    assert r["final position error"] == "3.00 cm"
    assert r["final heading error"] == "0.500°"
    assert r["clock"] == "wall clock"
    assert r["time per phase"] == "start 0.2 s · rotate 1.0 s · step1 2.0 s · step2 1.0 s · done 0.2 s"
    assert r["servoing time"].startswith("4.0 s")  # first motion (0.2 s) to done (4.2 s)
    assert r["frames"].startswith("0 processed (measurements), 8 dropped by the vision")  # last heartbeat
    assert r["start pose"] == "x +1.000 m, y +2.000 m, θ +85.9°"
    assert r["controller"] == "robust.yaml"

    no_tol = _rows(run_facts(read_log(_write_log(tmp_path / "b.mcap"))))
    assert no_tol["result"].startswith("NOT REACHED")
    assert "2.00 cm" in no_tol["tolerances"] and "names none" in no_tol["tolerances"]


def test_a_robot_runs_result_is_unknown_without_ground_truth(tmp_path):
    r = _rows(run_facts(read_log(_write_log(tmp_path / "r.mcap", gt=False))))
    assert r["result"] == "unknown (controller phase done)" and "no ground truth" in r["decided by"]
    assert "tolerances" not in r and r["final position error"] == "-"


def test_a_lockstep_log_says_its_time_is_simulated(tmp_path):
    assert _rows(run_facts(read_log(_write_log(tmp_path / "l.mcap", clock="simulated"))))["clock"] == (
        "simulated (lockstep)"
    )
    assert _rows(run_facts(read_log(_write_log(tmp_path / "w.mcap", clock="wall"))))["clock"] == "wall clock"


def test_the_summary_decides_when_it_is_the_runs(tmp_path):
    log = read_log(_write_log(tmp_path / "a.mcap"))
    s = {"run_id": "r1", "reached": True, "outcome": "done", "final_position_error_m": 0.0041,
         "final_heading_error_deg": 0.07, "time_s": 12.25, "commands_sent": 99}
    r = _rows(run_facts(log, s))
    assert r["result"] == "REACHED (done)" and "summary.json" in r["decided by"]
    assert r["final position error"] == "0.41 cm" and r["servoing time"].startswith("12.2 s")
    assert "99 sent to the base" in r["velocity commands"]


@pytest.mark.slow
def test_the_page_is_a_table_with_each_value_once_and_a_topic_table(tmp_path):
    path = _write_log(tmp_path / "run.mcap", clock="simulated", run_yaml={"pos_tol_m": 0.02,
                                                                          "heading_tol_deg": 1.0})
    (tmp_path / "summary.json").write_text(json.dumps({"run_id": "another-run", "reached": True}))
    page = html.unescape(make_report(path).read_text())
    assert "simulated (lockstep)" in page
    assert "of run another-run, not of this log's run r1: not used" in page  # not this run's summary
    assert "NOT REACHED" in page
    assert page.count("final position error") == 1 and page.count("3.00 cm") == 1
    assert "{" not in page[page.index("<body>"):] and "final_position_error_m" not in page  # no raw dicts
    topics = {t: (ty, n, r) for t, ty, n, r in topic_table(read_log(path))}
    assert topics["controller/state"][:2] == ("ControllerState", 45)
    assert topics["controller/state"][2] == pytest.approx(10.0)
    assert topics["sim/ground_truth"][2] == pytest.approx(20.0)
    assert re.search(r"<code>sim/ground_truth</code></td><td>GroundTruth</td><td class=n>50</td>"
                     r"<td class=n>20\.0</td>", page)
    for png in ("fig6_outputs_trajectory.png", "fig7_velocities.png", "fig8_step2.png", "fig9_experiment.png",
                "fig11_feature_motion.png"):
        assert png in page and (tmp_path / "report" / png).read_bytes()[:8] == PNG


@pytest.mark.slow
def test_the_command_reports_a_log_and_a_run_folder(tmp_path, capsys):
    from omniservo.cli import main

    path = _write_log(tmp_path / "run.mcap")
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "r1")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "r1" / "index.html")
    assert main(["report", str(path), "--out", str(tmp_path / "r2")]) == 0
    assert (tmp_path / "r2" / "index.html").is_file()
    assert main(["report", str(tmp_path / "r2")]) == 2
    assert "neither a campaign folder (campaign.json) nor a run folder (run.mcap)" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------
# the campaign page


def _run(i: int, reached: bool, cause: str, pos: float | None, head: float | None, **kw) -> dict:
    th = 0.3 * i
    r = {
        "index": i, "seed": 100 + i, "start": [math.cos(i), math.sin(i) + 1.0, th],
        "distance_m": 1.0 + i / 10,
        "reached": reached, "cause": cause, "final_position_error_m": pos, "final_heading_error_deg": head,
        "time_s": 10.0 + i, "path_length_m": 2.0, "path_ratio": 1.0 + i / 10, "time_ratio": 2.0 + i / 10,
        "frames_processed": 100, "frames_dropped": 1, "run_dir": None, "log": None, "report": None,
        "rerun": f"omniservo sim --lockstep --start {i} 1 {th}", "error": None, "wall_s": 2.5,
    }
    r.update(kw)
    return r


RUNS = [
    _run(0, True, "reached", 0.001, 0.1),
    _run(1, True, "reached", 0.002, 0.2),
    _run(2, True, "reached", 0.003, 0.3),
    _run(3, True, "reached", 0.004, 0.4),
    _run(4, False, "timeout", 0.30, 5.0, run_dir="runs/0004", log="runs/0004/run.mcap",
         report="runs/0004/report/index.html"),
    _run(5, False, "lost_features", 0.05, 2.0, run_dir="runs/0005", log="runs/0005/run.mcap", report=None),
    _run(6, False, "error", None, None, error="RuntimeError: the run raised", time_s=None,
         frames_processed=None, frames_dropped=None),
    _run(7, False, "timeout", 0.8, 30.0),
]


def test_campaign_summary_numbers():
    s = campaign_summary(RUNS)
    assert (s["runs"], s["reached"], s["failures"], s["reached_pct"]) == (8, 4, 4, 50.0)
    pos = s["final_position_error_m"]  # over the 7 runs with a value: .001 .002 .003 .004 .05 .3 .8
    assert pos["n"] == 7 and pos["median"] == pytest.approx(0.004) and pos["max"] == pytest.approx(0.8)
    assert pos["p95"] == pytest.approx(0.3 + 0.7 * 0.5, rel=1e-9)  # linear between the 6th and 7th
    assert s["time_s"] == {"median": 11.5, "p95": pytest.approx(12.85), "max": 13.0, "n": 4}  # reached only
    assert s["time_ratio"]["max"] == pytest.approx(2.3)
    assert s["causes"] == {"timeout": 2, "lost_features": 1, "error": 1}
    assert list(s["causes"]) == ["timeout", "lost_features", "error"]  # most first, then the known order
    assert (s["frames_processed"], s["frames_dropped"], s["errors"]) == (700, 7, 1)
    assert s["dropped_pct"] == pytest.approx(100 * 7 / 707)
    assert s["wall_s"] == pytest.approx(20.0)
    # a failure naming no cause, or "reached" by mistake, is "not_reached"; one that raised is "error"
    odd = [_run(0, False, None, 0.1, 1.0), _run(1, False, "reached", 0.1, 1.0),
           _run(2, False, None, None, None, error="boom")]
    assert campaign_summary(odd)["causes"] == {"not_reached": 2, "error": 1}
    empty = campaign_summary([])
    assert empty["runs"] == 0 and empty["reached_pct"] is None and empty["final_position_error_m"]["n"] == 0
    assert "runs" in format_campaign_summary(empty)


def test_the_terminal_table_is_aligned_and_says_each_number():
    text = format_campaign_summary(campaign_summary(RUNS))
    lines = text.splitlines()
    col = {len(ln) - len(ln[ln.index("  "):].lstrip()) for ln in lines}
    assert len(col) == 1, text  # every value starts in the same column
    assert re.search(r"^reached\s+4 \(50\.0 %\)$", text, re.M)
    assert re.search(
        r"final position error\s+median\s+0\.40 cm\s+p95\s+65\.00 cm\s+max\s+80\.00 cm\s+\(7 runs\)", text
    )
    assert re.search(r"^failures\s+4: timeout 2, lost_features 1, error 1$", text, re.M)
    assert "700 processed, 7 dropped (1.0 %)" in text


def _campaign(d: Path, runs=RUNS, tail: str = "") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "campaign.json").write_text(json.dumps({
        "settings": {"scenario": "paper_section6", "base": "pioneer", "controller": "robust",
                     "controller_set": [], "seed": 1, "starts": len(runs), "min_distance_m": 0.3,
                     "max_distance_m": 5.0,
                     "pos_tol_m": 0.02, "heading_tol_deg": 1.0, "jobs": 2, "executor": "local",
                     "keep_logs": "failures", "clock": "simulated"},
        "command": "omniservo study sil --starts 8 --seed 1",
    }))
    (d / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in runs) + tail)
    for r in runs:
        for k in ("log", "report"):
            if r.get(k):
                (d / r[k]).parent.mkdir(parents=True, exist_ok=True)
                (d / r[k]).write_text("x")
    return d


def test_the_campaign_page_lists_the_failures_with_working_links(tmp_path):
    d = _campaign(tmp_path / "camp")
    page_path = make_campaign_report(d)
    assert page_path == d / "index.html"
    page = page_path.read_text()
    for png in ("campaign_outcome_map.png", "campaign_errors.png"):
        assert png in page and (d / png).read_bytes()[:8] == PNG and (d / png).stat().st_size > 10_000
    failures = page[page.index("<h2>Failures (4)</h2>"):page.index("every run (8)")]
    for r in RUNS:
        assert (r["rerun"] in failures) == (not r["reached"])
    assert "RuntimeError: the run raised" in failures and failures.count("(not kept)") == 2
    hrefs = re.findall(r'href="([^"]+)"', failures)
    assert sorted(hrefs) == sorted(["runs/0004/report/index.html", "runs/0004/run.mcap", "runs/0004",
                                    "runs/0005/run.mcap", "runs/0005"])
    assert all((d / h).exists() for h in hrefs)
    assert "4 of 8 reached (50.0 %)" in page and "simulated (lockstep)" in page
    assert "omniservo study sil --starts 8 --seed 1" in page
    assert "position tolerance</th><td>0.02 m" in page

    other = make_campaign_report(d, tmp_path / "elsewhere")  # links still lead to the campaign's files
    hrefs = re.findall(r'href="([^"]+)">report', other.read_text())
    assert hrefs and all((other.parent / h).resolve().is_file() for h in hrefs)


def test_a_campaign_being_written_is_read_up_to_its_last_whole_line(tmp_path):
    d = _campaign(tmp_path / "camp", tail='{"index": 8, "reached": tr')
    _, runs, note = load_campaign(d)
    assert len(runs) == 8 and "cut short (line 9)" in note
    assert "cut short (line 9): left out" in make_campaign_report(d).read_text()


def test_a_campaign_with_no_run_finished_yet_still_has_a_page(tmp_path):
    d = _campaign(tmp_path / "camp", runs=[])
    page = make_campaign_report(d).read_text()
    assert "<h2>Failures (0)</h2>" in page and (d / "campaign_outcome_map.png").read_bytes()[:8] == PNG


@pytest.mark.parametrize(
    "change, words",
    [
        ({"reached": "yes"}, "line 3: field 'reached': expected true or false, got 'yes'"),
        ({"time_s": "12 s"}, "line 3: field 'time_s': expected a number or null, got '12 s'"),
        ({"start": [1.0, 2.0]}, "line 3: field 'start': expected [x, y, theta]"),
        ({"rerun": 5}, "line 3: field 'rerun': expected text or null, got 5"),
    ],
)
def test_a_bad_run_record_is_named_by_line_and_field(tmp_path, change, words):
    runs = [dict(r) for r in RUNS]
    runs[2].update(change)
    with pytest.raises(CampaignError, match=re.escape(words)):
        load_campaign(_campaign(tmp_path / "camp", runs))


def test_bad_campaign_folders_are_named(tmp_path):
    with pytest.raises(CampaignError, match="no campaign.json: not a campaign folder"):
        load_campaign(tmp_path)
    d = _campaign(tmp_path / "c")
    (d / "runs.jsonl").write_text("not json\n" + json.dumps(RUNS[0]) + "\n")
    with pytest.raises(CampaignError, match=r"runs.jsonl line 1: not JSON"):
        load_campaign(d)
    (d / "runs.jsonl").write_text("[1, 2]\n")
    with pytest.raises(CampaignError, match=r"line 1: expected a JSON object, got list"):
        load_campaign(d)
    (d / "runs.jsonl").unlink()
    with pytest.raises(CampaignError, match="no runs.jsonl"):
        load_campaign(d)
    (d / "campaign.json").write_text('{"settings": [1]}')
    with pytest.raises(CampaignError, match="field 'settings': expected an object, got list"):
        load_campaign(d)


def test_the_command_reports_a_campaign_folder(tmp_path, capsys):
    from omniservo.cli import main

    d = _campaign(tmp_path / "camp")
    assert main(["report", str(d)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(format_campaign_summary(campaign_summary(RUNS)))
    assert out.strip().endswith(str(d / "index.html"))
    assert main(["report", str(d), "--out", str(tmp_path / "page")]) == 0
    assert (tmp_path / "page" / "index.html").is_file()
    assert (tmp_path / "page" / "campaign_errors.png").is_file()
    capsys.readouterr()
    (d / "runs.jsonl").write_text('{"index": 0}\n')
    assert main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("omniservo report: ") and "line 1: field 'reached'" in err
    assert len(err.splitlines()) == 1


def test_a_guarded_run_has_the_guard_figure_and_its_state_times_in_one_row(tmp_path):
    """Range readings and guard states in the log: the page gets ``guard_ranges.png`` and one row with
    the time in each state, the nearest obstacle, readings and invalid; a log without them gets neither."""
    plain = _write_log(tmp_path / "plain.mcap")
    page = make_report(plain, tmp_path / "plain")
    assert not (tmp_path / "plain" / "guard_ranges.png").exists() and "obstacle guard" not in page.read_text()
    w = McapLogWriter(tmp_path / "g.mcap")
    states = ["free"] * 10 + ["slowing"] * 5 + ["stopped"] * 20 + ["free"] * 3  # 10 Hz
    for i, st in enumerate(states):
        t = T0 + i * 100_000_000
        g = M.GuardState(stamp=t, seq=i, state=st, nearest_m=1.0 - 0.02 * i if i < 35 else math.inf,
                         readings=10 * i, invalid=2)
        w.write("guard/state", M.encode(g), "GuardState", i, t, t)
        for k, name in enumerate(("sonar3", "sonar4", "sonar9")):
            r = M.Range(stamp=t, seq=0, frame_id=name, field_of_view=0.5, min_range=0.1, max_range=5.0,
                        range=5.0 if name == "sonar9" else 1.2 - 0.02 * i)
            w.write(f"base/range/{name}", M.encode(r), "Range", 3 * i + k, t, t)
    w.close()
    page = make_report(tmp_path / "g.mcap", tmp_path / "g")
    png = tmp_path / "g" / "guard_ranges.png"
    assert png.read_bytes().startswith(PNG) and 'src="guard_ranges.png"' in page.read_text()
    row = _rows(run_facts(read_log(tmp_path / "g.mcap")))["obstacle guard"]
    assert row == ("free 1.2 s · slowing 0.5 s · stopped 2.0 s; nearest obstacle 0.32 m; 370 readings, "
                   "2 invalid")
