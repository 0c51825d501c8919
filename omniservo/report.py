"""``omniservo report LOG``: the paper's figures from a run's log, as PNG files and one HTML page;
``omniservo report CAMPAIGN_DIR``: a campaign's page (summary, outcome map, errors, failures).

The run page opens with one table of the run's facts (:func:`run_facts`: reached or not against which
tolerances, final errors, times per phase, frames, commands, the run's settings, wall or simulated clock)
and a table of the log's topics, then the figures.

Figures (after Mariottini, Prattichizzo, Oriolo, Sec. VI):

* ``fig6_outputs_trajectory.png`` — (a) the outputs y1, y2 (rad) over time, (b) the trajectory in the goal
  frame (ground truth when the log has it, i.e. in SIL; the base's odometry mapped to the goal frame
  through the start pose, always);
* ``fig7_velocities.png`` — (a) u1 (m/s) and (b) u2 (rad/s): what the controller asked and what the
  driver sent (after the base's limits);
* ``fig8_step2.png`` — (a) s(t) (rad on the sphere) during step 2, (b) the trajectory of step 2;
* ``fig9_experiment.png`` — (a) y1, y2 in degrees with the phases shaded, (b) s in pixels;
* ``fig11_feature_motion.png`` — the motion of the matched features over the goal image, from their first
  position (circle) to the goal's (cross);
* ``guard_ranges.png`` (when the log has range readings or the obstacle guard's state) — (a) every range
  sensor's readings over time (``base/range/<sensor>``: sonars, rangefinders, OBSTACLE_DISTANCE sectors;
  "no echo" drawn at the sensor's maximum), the nearest few in colour, (b) the guard's state
  (``guard/state``: free, slowing, stopped, latched) and its nearest obstacle (m, clearance from the
  footprint) over time.

All times are seconds from the first controller state. Plots use matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import html
import json
import math
import os
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from omniservo import messages as M
from omniservo.recorder import LogContents, read_log

PHASE_COLOURS = {
    "start": "#eeeeee",
    "rotate": "#ffe9c7",
    "step1": "#dbe9ff",
    "align": "#f3dcff",
    "step2": "#dcf5dc",
    "done": "#f0f0f0",
}


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def _series(msgs: list[M.Message], *names: str) -> dict[str, np.ndarray]:
    out = {n: np.array([getattr(m, n) for m in msgs], dtype=float) for n in names}
    out["stamp"] = np.array([m.stamp for m in msgs], dtype=np.int64)
    return out


def _shade(ax, states: list[M.ControllerState], t0: int) -> None:
    if not states:
        return
    start = states[0]
    for prev, cur in zip(states, states[1:] + [None], strict=False):
        if cur is None or cur.phase != prev.phase:
            a = (start.stamp - t0) * 1e-9
            b = ((cur.stamp if cur else prev.stamp) - t0) * 1e-9
            ax.axvspan(a, b, color=PHASE_COLOURS.get(start.phase, "#ffffff"), alpha=0.6, lw=0)
            if b - a > 0.5:
                ax.text(
                    (a + b) / 2,
                    1.0,
                    start.phase,
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    color="#555555",
                )
            start = cur if cur else start


def _odom_in_goal_frame(odom: list[M.Odometry], start: tuple[float, float, float] | None):
    """Odometry (odometry frame, starting at the start pose) mapped to the goal frame through the start."""
    if not odom:
        return np.zeros(0), np.zeros(0)
    x = np.array([o.x for o in odom])
    y = np.array([o.y for o in odom])
    x, y = x - x[0], y - y[0]
    th0 = odom[0].theta
    c, s = math.cos(-th0), math.sin(-th0)
    xb, yb = c * x - s * y, s * x + c * y  # in the start body frame
    if start is None:
        return xb, yb
    sx, sy, st = start
    c, s = math.cos(st), math.sin(st)
    return sx + c * xb - s * yb, sy + s * xb + c * yb


def _start_pose(log: LogContents) -> tuple[float, float, float] | None:
    meta = log.metadata.get("run", {})
    if "start" in meta:
        try:
            v = json.loads(meta["start"])
            return float(v[0]), float(v[1]), float(v[2])
        except (ValueError, TypeError, IndexError):
            return None
    return None


def feature_tracks(meas: list[M.EpipolarMeasurement]) -> dict[tuple[float, float], np.ndarray]:
    """For each goal feature (its goal-image pixel), its current-image positions over the run (px), in
    time order. Features are identified by their goal pixel, which a tracked correspondence keeps."""
    tracks: dict[tuple[float, float], list[tuple[float, float]]] = {}
    for m in meas:
        g = np.asarray(m.goal_uv, float).reshape(-1, 2)
        c = np.asarray(m.current_uv, float).reshape(-1, 2)
        for gi, ci in zip(g, c, strict=True):
            tracks.setdefault((round(float(gi[0]), 1), round(float(gi[1]), 1)), []).append((ci[0], ci[1]))
    return {k: np.array(v) for k, v in tracks.items()}


def make_report(
    log_path: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None, max_tracks: int = 40
) -> Path:
    """Write the figures and ``index.html`` to ``out_dir`` (default ``<log folder>/report``); returns the
    HTML file's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log_path = Path(log_path)
    out = Path(out_dir) if out_dir else log_path.parent / "report"
    out.mkdir(parents=True, exist_ok=True)
    log = read_log(log_path)
    states: list[M.ControllerState] = log.decoded("controller/state")  # type: ignore[assignment]
    meas: list[M.EpipolarMeasurement] = log.decoded("vision/measurement")  # type: ignore[assignment]
    gt: list[M.GroundTruth] = log.decoded("sim/ground_truth")  # type: ignore[assignment]
    odom: list[M.Odometry] = log.decoded("base/odom")  # type: ignore[assignment]
    status: list[M.BaseStatus] = log.decoded("base/status")  # type: ignore[assignment]
    stamps = [m.stamp for m in states] or [m.log_time for m in log.messages] or [0]
    t0 = min(stamps)

    def tt(st):
        return (np.asarray(st, dtype=np.int64) - t0) * 1e-9

    start = _start_pose(log)
    figs: list[tuple[str, str]] = []

    # Fig. 6: outputs and trajectory
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    if meas:
        s = _series(meas, "y1", "y2")
        a.plot(tt(s["stamp"]), s["y1"], label="y1")
        a.plot(tt(s["stamp"]), s["y2"], label="y2")
    _shade(a, states, t0)
    a.set(xlabel="t (s)", ylabel="rad", title="(a) outputs y1, y2")
    _legend(a)
    a.grid(alpha=0.3)
    if gt:
        g = _series(gt, "x", "y")
        b.plot(g["x"], g["y"], "k-", label="ground truth")
    ox, oy = _odom_in_goal_frame(odom, start if start else ((gt[0].x, gt[0].y, gt[0].theta) if gt else None))
    if len(ox):
        b.plot(ox, oy, "--", color="tab:orange", label="odometry")
    b.plot([0], [0], "r+", ms=14, mew=2, label="goal")
    b.annotate("", xy=(0, 0.25), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "r"})
    if start:
        b.plot([start[0]], [start[1]], "go", label="start")
    b.set(xlabel="x (m)", ylabel="y (m)", title="(b) robot trajectory (goal frame)")
    b.axis("equal")
    _legend(b)
    b.grid(alpha=0.3)
    fig.suptitle("Fig. 6 — outputs and trajectory")
    fig.tight_layout()
    figs.append(("fig6_outputs_trajectory.png", "Fig. 6 — outputs y1, y2 and the robot trajectory"))
    fig.savefig(out / figs[-1][0], dpi=110)
    plt.close(fig)

    # Fig. 7: velocities
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.0))
    if states:
        s = _series(states, "u1", "u2")
        a.plot(tt(s["stamp"]), s["u1"], label="asked (controller)")
        b.plot(tt(s["stamp"]), s["u2"], label="asked (controller)")
    if status:
        s = _series(status, "u1_sent", "u2_sent")
        a.plot(tt(s["stamp"]), s["u1_sent"], label="sent (driver)", alpha=0.8)
        b.plot(tt(s["stamp"]), s["u2_sent"], label="sent (driver)", alpha=0.8)
    for ax, title, unit in ((a, "(a) linear velocity u1", "m/s"), (b, "(b) angular velocity u2", "rad/s")):
        _shade(ax, states, t0)
        ax.set(xlabel="t (s)", ylabel=unit, title=title)
        _legend(ax)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 7 — control inputs")
    fig.tight_layout()
    figs.append(("fig7_velocities.png", "Fig. 7 — linear and angular velocity"))
    fig.savefig(out / figs[-1][0], dpi=110)
    plt.close(fig)

    # Fig. 8: step 2
    step2 = [m for m in states if m.phase == "step2"]
    t_a = step2[0].stamp if step2 else None
    t_b = step2[-1].stamp if step2 else None
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.0))
    if meas and t_a is not None:
        sel = [m for m in meas if t_a <= m.stamp <= t_b]
        if sel:
            s = _series(sel, "s")
            a.plot(tt(s["stamp"]), np.abs(s["s"]), "b-")
            a.set_yscale("log")
    a.set(xlabel="t (s)", ylabel="|s| (rad)", title="(a) feature distance s during step 2")
    a.grid(alpha=0.3, which="both")
    if gt and t_a is not None:
        sel = [g for g in gt if t_a <= g.stamp <= t_b]
        if sel:
            b.plot([g.x for g in sel], [g.y for g in sel], "k-", label="ground truth")
    b.plot([0], [0], "r+", ms=14, mew=2, label="goal")
    b.set(xlabel="x (m)", ylabel="y (m)", title="(b) trajectory in step 2")
    b.axis("equal")
    _legend(b)
    b.grid(alpha=0.3)
    fig.suptitle("Fig. 8 — second step")
    fig.tight_layout()
    figs.append(("fig8_step2.png", "Fig. 8 — step 2: s(t) and the trajectory"))
    fig.savefig(out / figs[-1][0], dpi=110)
    plt.close(fig)

    # Fig. 9: outputs in degrees, s in pixels
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.0))
    if meas:
        s = _series(meas, "y1", "y2", "s_px")
        a.plot(tt(s["stamp"]), np.degrees(s["y1"]), label="y1")
        a.plot(tt(s["stamp"]), np.degrees(s["y2"]), label="y2")
        b.plot(tt(s["stamp"]), np.abs(s["s_px"]), "b-")
    for ax in (a, b):
        _shade(ax, states, t0)
        ax.grid(alpha=0.3)
    a.set(xlabel="t (s)", ylabel="deg", title="(a) outputs y1, y2")
    _legend(a)
    b.set(xlabel="t (s)", ylabel="|s| (px)", title="(b) feature distance on the epipolar conics")
    fig.suptitle("Fig. 9 — outputs and feature distance")
    fig.tight_layout()
    figs.append(("fig9_experiment.png", "Fig. 9 — outputs (deg) and the feature distance (px)"))
    fig.savefig(out / figs[-1][0], dpi=110)
    plt.close(fig)

    # Fig. 11: feature motion over the goal image
    fig, ax = plt.subplots(figsize=(7.5, 6))
    goal_png = log.attachments.get("goal.png")
    if goal_png:
        import cv2

        img = cv2.imdecode(np.frombuffer(goal_png, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            ax.imshow(img, cmap="gray")
    # the last translation (step 2 after the final alignment): features slide along their epipolar conics
    last_step2 = None
    for prev, cur in zip(states, states[1:], strict=False):
        if cur.phase == "step2" and prev.phase != "step2":
            last_step2 = cur.stamp
    sel = [m for m in meas if last_step2 is None or m.stamp >= last_step2]
    tracks = feature_tracks(sel)
    longest = sorted(tracks.items(), key=lambda kv: -len(kv[1]))[:max_tracks]
    for (gu, gv), pts in longest:
        jump = np.flatnonzero(np.hypot(*np.diff(pts, axis=0).T) > 25.0) + 1  # a re-match, not a motion
        for seg in np.split(pts, jump):
            ax.plot(seg[:, 0], seg[:, 1], "-", lw=1.0, color="yellow", alpha=0.9)
        ax.plot(pts[0, 0], pts[0, 1], "o", mfc="none", mec="cyan", ms=6)
        ax.plot(gu, gv, "x", color="red", ms=6, mew=1.5)
    ax.set(
        title=f"Fig. 11 — feature motion in the last step 2 over the goal image\n"
        f"({len(longest)} features: first position o, goal x)"
    )
    ax.axis("off")
    fig.tight_layout()
    figs.append(
        ("fig11_feature_motion.png", "Fig. 11 — feature motion on the image plane over the goal image")
    )
    fig.savefig(out / figs[-1][0], dpi=110)
    plt.close(fig)

    if _guard_figure(log, out / "guard_ranges.png", tt, states, t0):
        figs.append(("guard_ranges.png", "Obstacle guard — range readings per sensor, the guard's state and "
                                         "the nearest obstacle"))

    summary, note = _summary_next_to(log_path, log)
    page = out / "index.html"
    page.write_text(_html(log_path, figs, run_facts(log, summary, note), topic_table(log)), encoding="utf-8")
    return page


GUARD_STATES = ("free", "slowing", "stopped", "latched")
GUARD_COLOURS = {"free": "tab:green", "slowing": "tab:orange", "stopped": "tab:red", "latched": "purple"}
#: sensors drawn in colour (the nearest readings); the others in grey
GUARD_COLOURED = 8


def range_series(log: LogContents) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """Sensor name -> (stamps ns, ranges m, max_range m) from the ``base/range/<sensor>`` topics."""
    out = {}
    for topic in sorted(t for t in log.topics if t.startswith("base/range/")):
        msgs = log.decoded(topic)
        if not msgs:
            continue
        name = topic.removeprefix("base/range/")
        st = np.array([m.stamp for m in msgs], dtype=np.int64)
        r = np.array([m.range for m in msgs], dtype=float)  # type: ignore[attr-defined]
        out[name] = (st, r, float(msgs[-1].max_range))  # type: ignore[attr-defined]
    return out


def guard_durations(guard: list[M.Message]) -> dict[str, float]:
    """s in each guard state, from the ``guard/state`` messages (a state lasts until the next message;
    the last one gets no time)."""
    out: dict[str, float] = {}
    for a, b in zip(guard, guard[1:], strict=False):
        out[a.state] = out.get(a.state, 0.0) + max(0.0, (b.stamp - a.stamp) * 1e-9)  # type: ignore[attr-defined]
    if guard and guard[-1].state not in out:  # type: ignore[attr-defined]
        out[guard[-1].state] = 0.0  # type: ignore[attr-defined]
    return out


def _guard_figure(log: LogContents, path: Path, tt, states, t0: int) -> bool:
    """The obstacle guard's figure (see the module docstring); False (nothing written) when the log has
    neither range readings nor guard states."""
    import matplotlib.pyplot as plt

    ranges = range_series(log)
    guard = log.decoded("guard/state")
    if not ranges and not guard:
        return False
    fig, (a, b) = plt.subplots(2, 1, figsize=(11, 6.6), sharex=True)

    def closest(name: str) -> float:
        _, r, rmax = ranges[name]
        echo = r[np.isfinite(r) & (r < rmax)]
        return float(echo.min()) if echo.size else math.inf

    order = sorted(ranges, key=closest)  # the nearest sensors in colour
    grey = 0
    for k, name in enumerate(order):
        st, r, rmax = ranges[name]
        shown = np.minimum(r, rmax)
        if k < GUARD_COLOURED and math.isfinite(closest(name)):
            a.plot(tt(st), shown, ".-", ms=2, lw=0.7, label=name)
        else:
            a.plot(tt(st), shown, "-", lw=0.5, color="0.75")
            grey += 1
    _shade(a, states, t0)
    title = "(a) range readings per sensor (m; no echo at the sensor's maximum)"
    if grey:
        title += f"; {grey} other sensors in grey"
    a.set_ylabel("range (m)")
    a.set_title(title, pad=12)
    a.grid(alpha=0.3)
    if ranges and len(order) > grey:
        a.legend(fontsize=7, ncol=4, loc="upper right")
    if guard:
        gs = _series(guard, "nearest_m")
        t = tt(gs["stamp"])
        level = np.array([GUARD_STATES.index(m.state) if m.state in GUARD_STATES else -1  # type: ignore[attr-defined]
                          for m in guard])
        b.step(t, level, where="post", color="k", lw=1.0)
        for i, name in enumerate(GUARD_STATES):
            sel = level == i
            if sel.any():
                b.scatter(t[sel], level[sel], s=6, color=GUARD_COLOURS[name])
        b.set_yticks(range(len(GUARD_STATES)), GUARD_STATES)
        b.set_ylim(-0.5, len(GUARD_STATES) - 0.5)
        c = b.twinx()
        near = np.where(np.isfinite(gs["nearest_m"]), gs["nearest_m"], np.nan)
        c.plot(t, near, color="tab:blue", lw=1.0)
        c.set_ylabel("nearest obstacle (m)", color="tab:blue")
        c.set_ylim(bottom=0)
        dur = guard_durations(guard)
        b.set_title(pad=12, label="(b) the guard's state (black) and its nearest obstacle (blue): "
                    + " · ".join(f"{k} {v:.1f} s" for k, v in dur.items()))
    else:
        b.set_title("(b) no guard/state in the log (the guard off, or an older log)")
    _shade(b, states, t0)
    b.set(xlabel="t (s)")
    b.grid(alpha=0.3)
    fig.suptitle("Obstacle guard")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ----------------------------------------------------------------------------------------------------
# The run's facts: one table a reader takes in at a glance (each value once), and the topics
# ----------------------------------------------------------------------------------------------------

#: The SIL's tolerances (``omniservo sim``), used when a log names none.
DEFAULT_POS_TOL_M = 0.02
DEFAULT_HEADING_TOL_DEG = 1.0

Facts = list[tuple[str, list[tuple[str, str]]]]  #: sections of (label, value) rows


def _summary_next_to(log_path: Path, log: LogContents) -> tuple[dict[str, Any] | None, str]:
    """``summary.json`` next to the log when it is this run's (same run id); else None and why not."""
    p = log_path.parent / "summary.json"
    if not p.is_file():
        return None, ""
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        return None, f"{p.name} next to the log is not readable JSON ({e}): not used"
    if not isinstance(s, dict):
        return None, f"{p.name} next to the log is not a JSON object: not used"
    rid, lid = s.get("run_id"), log.metadata.get("run", {}).get("run_id")
    if rid and lid and rid != lid:
        return None, f"{p.name} next to the log is of run {rid}, not of this log's run {lid}: not used"
    return s, ""


def _yaml_attachment(log: LogContents, name: str) -> dict[str, Any]:
    """An attached YAML mapping ({} when absent or not a mapping: the report shows what it can)."""
    import yaml

    from robot_driver.safe_yaml import load_yaml

    text = log.attachments.get(name)
    if text is None:
        return {}
    try:
        d = load_yaml(f"{log.path}: attachment {name}", text=text)
    except yaml.YAMLError:
        return {}
    return d if isinstance(d, dict) else {}


def _num(v: Any) -> float | None:
    """A finite float, or None (absent, null, NaN, not a number)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _fmt(v: Any, fmt: str, unit: str = "") -> str:
    x = _num(v)
    return "-" if x is None else f"{format(x, fmt)}{unit}"


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def phase_times(states: list[M.ControllerState]) -> list[tuple[str, float, int]]:
    """(phase, seconds, times entered) in the order first entered; a phase lasts from its first state to the
    next phase's first state (the last one to the last state)."""
    out: dict[str, list[float]] = {}
    for i, m in enumerate(states):
        nxt = states[i + 1].stamp if i + 1 < len(states) else m.stamp
        entry = out.setdefault(m.phase, [0.0, 0])
        entry[0] += (nxt - m.stamp) * 1e-9
        if i == 0 or states[i - 1].phase != m.phase:
            entry[1] += 1
    return [(k, v[0], int(v[1])) for k, v in out.items()]


def _last_counters(log: LogContents, node: str) -> dict[str, float]:
    hb = log.decoded(f"heartbeat/{node}")
    if not hb:
        return {}
    h = hb[-1]
    return dict(zip(h.counters, h.values, strict=False))  # type: ignore[attr-defined]


def _rate(stamps: list[int]) -> float | None:
    if len(stamps) < 2 or stamps[-1] <= stamps[0]:
        return None
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)


def _start_of(log: LogContents, run_yaml: dict[str, Any]) -> tuple[float, float, float] | None:
    start = _start_pose(log)
    if start is None and isinstance(run_yaml.get("start"), list) and len(run_yaml["start"]) == 3:
        vals = [_num(v) for v in run_yaml["start"]]
        if all(v is not None for v in vals):
            start = tuple(vals)  # type: ignore[assignment]
    return start


def _pose_text(x: float, y: float, th: float) -> str:
    return f"x {x:+.3f} m, y {y:+.3f} m, θ {math.degrees(th):+.1f}°"


def run_facts(log: LogContents, summary: dict[str, Any] | None = None, note: str = "") -> Facts:
    """The report page's header table: result, times, frames, commands, settings, the log; each value once.

    ``summary``: the run's ``summary.json`` (``omniservo sim``) when there is one: its ``reached`` and final
    errors are the ones the run decided with; without it the result is computed from the log's final
    ground truth against the tolerances in the log's ``run.yaml`` (the SIL's 2 cm / 1° if it names none).
    """
    states: list[M.ControllerState] = log.decoded("controller/state")  # type: ignore[assignment]
    meas: list[M.EpipolarMeasurement] = log.decoded("vision/measurement")  # type: ignore[assignment]
    gt: list[M.GroundTruth] = log.decoded("sim/ground_truth")  # type: ignore[assignment]
    meta = log.metadata.get("run", {})
    run_yaml = _yaml_attachment(log, "run.yaml")
    summary = summary or {}
    facts: Facts = []

    # -- result
    pos_tol, head_tol = _num(run_yaml.get("pos_tol_m")), _num(run_yaml.get("heading_tol_deg"))
    tol_from = "run.yaml in the log"
    if pos_tol is None or head_tol is None:
        pos_tol, head_tol = DEFAULT_POS_TOL_M, DEFAULT_HEADING_TOL_DEG
        tol_from = "the SIL defaults: the log names none"
    final_phase = states[-1].phase if states else None
    if gt:
        g = gt[-1]
        pos_err: float | None = math.hypot(g.x, g.y)
        head_err: float | None = abs(math.degrees(_wrap(g.theta - math.pi / 2)))
        final_pose = _pose_text(g.x, g.y, g.theta)
    else:
        pos_err = head_err = None
        final_pose = "-"
    if "reached" in summary:
        reached: bool | None = bool(summary["reached"])
        s_pos = _num(summary.get("final_position_error_m"))
        s_head = _num(summary.get("final_heading_error_deg"))
        pos_err = s_pos if s_pos is not None else pos_err  # the numbers the run decided with
        head_err = s_head if s_head is not None else head_err
        fp = summary.get("final_pose")
        if isinstance(fp, list) and len(fp) == 3 and all(_num(v) is not None for v in fp):
            final_pose = _pose_text(*fp)
        decided = "the run's summary.json (final ground truth, controller done, no process failed)"
    elif pos_err is not None and head_err is not None:
        reached = final_phase == "done" and pos_err <= pos_tol and head_err <= head_tol
        decided = "tolerances from the log; final ground truth, controller phase done"
    else:
        reached = None
        decided = "no ground truth in the log (a robot run): the final phase says what the controller saw"
    result = {True: "REACHED", False: "NOT REACHED", None: "unknown"}[reached]
    outcome = summary.get("outcome") or (f"controller phase {final_phase}" if final_phase else "")
    rows = [
        ("result", result + (f" ({outcome})" if outcome else "")),
        ("decided by", decided),
        ("final position error", _fmt(None if pos_err is None else pos_err * 100, ".2f", " cm")),
        ("final heading error", _fmt(head_err, ".3f", "°")),
        ("final pose (goal frame)", final_pose),
    ]
    if reached is not None:
        tol = f"position {pos_tol * 100:.2f} cm, heading {head_tol:.2f}° ({tol_from})"
        rows.insert(2, ("tolerances", tol))
    failure = summary.get("failure")
    if isinstance(failure, dict):
        rows.append(("failure", f"process {failure.get('process')}: {failure.get('reason')}"))
    if note:
        rows.append(("note", note))
    facts.append(("Result", rows))

    # -- times
    rows = []
    t_servo = _num(summary.get("time_s"))
    if t_servo is None and states:
        moving = next((m.stamp for m in states if m.u1 != 0.0 or m.u2 != 0.0), None)
        done = next((m.stamp for m in states if m.phase == "done"), None)
        if moving is not None:
            t_servo = ((done if done is not None else states[-1].stamp) - moving) * 1e-9
    rows.append(("servoing time", _fmt(t_servo, ".1f", " s") + " (first motion to done)"))
    if states:
        rows.append((
            "time per phase",
            " · ".join(f"{p} {s:.1f} s" + (f" ({k}×)" if k > 1 else "") for p, s, k in phase_times(states)),
        ))
    if log.messages:
        span = (log.messages[-1].log_time - log.messages[0].log_time) * 1e-9
        rows.append(("log length", f"{span:.1f} s"))
    clock = meta.get("clock", "wall")
    rows.append(("clock", "simulated (lockstep)" if clock == "simulated" else
                 ("wall clock" if clock == "wall" else f"{clock} (as the log says)")))
    facts.append(("Times", rows))

    # -- frames
    rows = []
    frames = log.topic("camera/image")
    vis = _last_counters(log, "vision")
    cam = _last_counters(log, "camera")
    dropped = _num(vis.get("frames_dropped"))
    if dropped is None:
        dropped = _num(summary.get("frames_dropped"))
    received = _num(vis.get("frames_received"))
    line = f"{len(meas)} processed (measurements), {_fmt(dropped, '.0f')} dropped by the vision"
    if received is not None:
        line += f", of {received:.0f} it received"
    rows.append(("frames", line))
    cam_line = f"{len(frames)} in the log"
    if cam:
        cam_line += (
            f"; the camera sent {_fmt(cam.get('frames'), '.0f')}, dropped {_fmt(cam.get('dropped'), '.0f')}"
        )
        if _num(cam.get("render_errors")):
            cam_line += f", {_fmt(cam.get('render_errors'), '.0f')} render errors"
    rows.append(("camera frames", cam_line))
    if meas:
        q: dict[str, int] = {}
        for m in meas:
            q[m.quality] = q.get(m.quality, 0) + 1
        ranked = sorted(q.items(), key=lambda kv: -kv[1])
        rows.append(("measurement qualities", " · ".join(f"{k} {v}" for k, v in ranked)))
        lat = np.array([m.latency_s for m in meas], float)
        lat = lat[np.isfinite(lat)]
        if lat.size:
            rows.append(("vision latency", f"median {np.median(lat) * 1e3:.0f} ms, p95 "
                         f"{np.percentile(lat, 95) * 1e3:.0f} ms (frame stamp to measurement)"))
    facts.append(("Frames", rows))

    # -- commands
    drv = _last_counters(log, "driver")
    sent = _num(drv.get("commands_sent"))
    if sent is None:
        sent = _num(summary.get("commands_sent"))
    line = (
        f"{log.topics.get('controller/cmd_vel', 0)} from the controller, {_fmt(sent, '.0f')} sent to the base"
    )
    if _num(drv.get("rejected")):
        line += f", {_fmt(drv.get('rejected'), '.0f')} rejected by the driver"
    rows = [("velocity commands", line)]
    guard = log.decoded("guard/state")
    if guard:
        last = guard[-1]
        near = [m.nearest_m for m in guard if math.isfinite(m.nearest_m)]  # type: ignore[attr-defined]
        text = " · ".join(f"{k} {v:.1f} s" for k, v in guard_durations(guard).items())
        if near:
            text += f"; nearest obstacle {min(near):.2f} m"
        text += f"; {last.readings} readings, {last.invalid} invalid"  # type: ignore[attr-defined]
        rows.append(("obstacle guard", text))
    facts.append(("Commands", rows))

    # -- settings
    rows = []
    scen = _yaml_attachment(log, "scenario.yaml")
    camera = _yaml_attachment(log, "camera.yaml")
    scenario = meta.get("scenario") or run_yaml.get("scenario") or scen.get("name")
    if scenario:
        desc = scen.get("description")
        rows.append(("scenario", f"{scenario}" + (f" — {desc}" if isinstance(desc, str) else "")))
    base = meta.get("base") or run_yaml.get("base")
    if base:
        rows.append(("base", str(base) + (" (a real robot)" if meta.get("mode") == "robot" else "")))
    base_cfg = run_yaml.get("base_config")
    if base_cfg:
        rows.append(("base configuration", str(base_cfg)))
    start = _start_of(log, run_yaml)
    rows.append(("start pose", _pose_text(*start) if start else "-"))
    ctrl = _yaml_attachment(log, "controller.yaml")
    ctrl_name = run_yaml.get("controller")
    if ctrl_name or ctrl:
        rows.append(("controller", f"{ctrl_name or 'controller.yaml'}"
                     + (f" (mode {ctrl['mode']})" if "mode" in ctrl else "")))
    if camera:
        w, h = camera.get("width"), camera.get("height")
        parts = [str(scen["camera"])] if isinstance(scen.get("camera"), str) else []
        if camera.get("model"):
            parts.append(f"{camera['model']} model")
        if w and h:
            parts.append(f"{w}×{h} px")
        rows.append(("camera", ", ".join(parts) or "camera.yaml"))
    rate = _rate([f.stamp for f in frames])
    nominal = _num(scen.get("frame_rate"))
    fmt_name = frames[0].decode().format if frames else None  # type: ignore[attr-defined]
    rate_parts = []
    if nominal is not None:
        rate_parts.append(f"{nominal:g} Hz set")
    if rate is not None:
        rate_parts.append(f"{rate:.1f} Hz in the log")
    if fmt_name:
        rate_parts.append(str(fmt_name))
    if rate_parts:
        rows.append(("frame rate, format", ", ".join(rate_parts)))
    if "vision.yaml" in log.attachments:
        vy = _yaml_attachment(log, "vision.yaml")
        inner = vy.get("pipeline")
        vy = inner if isinstance(inner, dict) else vy
        rows.append(("vision settings", _flat(vy) or "the defaults"))
    run_id = meta.get("run_id") or run_yaml.get("run_id")
    if run_id:
        rows.append(("run id", str(run_id)))
    facts.append(("Settings", rows))

    # -- the log
    size = sum(p.stat().st_size for p in log.parts if p.is_file())
    line = f"{len(log.messages)} messages, {size / 2**20:.1f} MiB"
    if len(log.parts) > 1:
        line += f", {len(log.parts)} parts"
    line += f"; ends early: {log.truncation_error}" if log.truncated else "; complete"
    facts.append(("Log", [("log", line)]))
    return facts


def _flat(d: dict[str, Any], prefix: str = "") -> str:
    """``a=1, b.c=2`` for a nested mapping."""
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            inner = _flat(v, f"{prefix}{k}.")
            if inner:
                out.append(inner)
        else:
            out.append(f"{prefix}{k}={v}")
    return ", ".join(out)


def topic_table(log: LogContents) -> list[tuple[str, str, int, float | None]]:
    """(topic, type, count, rate Hz over the topic's own span of receive times), topics in name order."""
    by: dict[str, list[int]] = {}
    types: dict[str, str] = {}
    for m in log.messages:
        by.setdefault(m.topic, []).append(m.log_time)
        types.setdefault(m.topic, m.type_name)
    return [(t, types[t], len(v), _rate(v)) for t, v in sorted(by.items())]


_CSS = """body{font-family:sans-serif;margin:2em;max-width:1200px;color:#222} img{max-width:100%}
table{border-collapse:collapse;margin:0.5em 0 1.5em} td,th{padding:2px 12px 2px 0;vertical-align:top}
th{text-align:left;font-weight:normal;color:#555} th.sec{font-weight:bold;color:#222;padding-top:0.8em}
td.n{text-align:right;font-variant-numeric:tabular-nums} figure{margin:1.5em 0}
.ok{color:#fff;background:#2e7d32;padding:1px 8px;border-radius:3px}
.bad{color:#fff;background:#c62828;padding:1px 8px;border-radius:3px}
.unk{color:#fff;background:#777;padding:1px 8px;border-radius:3px}
code{background:#f4f4f4;padding:1px 4px} table.grid td,table.grid th{border-bottom:1px solid #eee}"""


def _badge(text: str) -> str:
    cls = "ok" if text.startswith("REACHED") else ("bad" if text.startswith("NOT REACHED") else "unk")
    word, _, rest = text.partition(" (")
    return f'<span class="{cls}">{html.escape(word)}</span>' + (f" ({html.escape(rest)}" if rest else "")


def _figures_html(figs: list[tuple[str, str]]) -> str:
    return "\n".join(
        f'<figure><img src="{html.escape(n)}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}'
        "</figcaption></figure>"
        for n, c in figs
    )


def _html(log_path: Path, figs: list[tuple[str, str]], facts: Facts, topics) -> str:
    rows = []
    for section, items in facts:
        rows.append(f'<tr><th class="sec" colspan="2">{html.escape(section)}</th></tr>')
        for k, v in items:
            cell = _badge(v) if k == "result" else html.escape(v)
            rows.append(f"<tr><th>{html.escape(k)}</th><td>{cell}</td></tr>")
    trows = "".join(
        f"<tr><td><code>{html.escape(t)}</code></td><td>{html.escape(ty)}</td><td class=n>{n}</td>"
        f"<td class=n>{'-' if r is None else f'{r:.1f}'}</td></tr>"
        for t, ty, n, r in topics
    )
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>omniservo report — {html.escape(log_path.name)}</title>
<style>{_CSS}</style></head>
<body><h1>omniservo run report</h1><p>Log: <code>{html.escape(str(log_path))}</code></p>
<table>{"".join(rows)}</table>
<h2>Topics</h2>
<table class="grid"><tr><th>topic</th><th>type</th><th>messages</th><th>rate (Hz)</th></tr>{trows}</table>
{_figures_html(figs)}
</body></html>
"""


# ----------------------------------------------------------------------------------------------------
# The campaign report (``omniservo study sil`` folders): summary, outcome map, error histograms, failures
# ----------------------------------------------------------------------------------------------------

#: Failure causes a campaign names (free text is allowed too), in the order the page lists them.
CAUSES = (
    "lost_features",
    "wrong_sign_epipole",
    "stalled_phase",
    "timeout",
    "safety_stop",
    "blocked",
    "error",
    "not_reached",
)
_CAUSE_MARKERS = dict(zip(CAUSES, ("X", "s", "D", "v", "P", "p", "*", "o"), strict=True))
_RUN_NUMBERS = (
    "distance_m",
    "final_position_error_m",
    "final_heading_error_deg",
    "time_s",
    "path_length_m",
    "path_ratio",
    "time_ratio",
    "frames_processed",
    "frames_dropped",
    "wall_s",
)
_RUN_TEXTS = ("cause", "run_dir", "log", "report", "rerun", "error")


_SETTING_LABELS = {
    "scenario": ("scenario", ""),
    "base": ("base", ""),
    "controller": ("controller", ""),
    "controller_set": ("controller overrides", ""),
    "seed": ("seed", ""),
    "starts": ("starts", ""),
    "min_distance_m": ("min start distance", " m"),
    "max_distance_m": ("max start distance", " m"),
    "pos_tol_m": ("position tolerance", " m"),
    "heading_tol_deg": ("heading tolerance", "°"),
    "jobs": ("jobs", ""),
    "executor": ("executor", ""),
    "keep_logs": ("logs kept", ""),
    "clock": ("clock", ""),
}
_SETTING_ORDER = {k: i for i, k in enumerate(_SETTING_LABELS)}


class CampaignError(ValueError):
    """A campaign folder that cannot be read: the message names the file, the line and the field."""


def failure_cause(run: dict[str, Any]) -> str | None:
    """None for a run that reached the goal; else its cause (``error`` when it raised, ``not_reached``
    when it names none)."""
    if run.get("reached") is True:
        return None
    cause = run.get("cause")
    if isinstance(cause, str) and cause and cause != "reached":
        return cause
    return "error" if run.get("error") else "not_reached"


def _stats(values: list[float]) -> dict[str, float | int | None]:
    v = np.array([x for x in (_num(x) for x in values) if x is not None], float)
    if not v.size:
        return {"median": None, "p95": None, "max": None, "n": 0}
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "n": int(v.size),
    }


def campaign_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The campaign's numbers from its runs (``runs.jsonl`` records), a pure function.

    Final errors over every run that has one; time, path ratio and time ratio over the runs that reached
    the goal (a failed run's time is its time limit, not a servoing time); frames summed; failures counted
    by cause, most frequent first. Missing values (null, NaN) are left out of the statistics; each
    statistic says over how many runs (``n``).
    """
    n = len(runs)
    reached = [r for r in runs if r.get("reached") is True]
    causes: dict[str, int] = {}
    for r in runs:
        c = failure_cause(r)
        if c is not None:
            causes[c] = causes.get(c, 0) + 1
    order = {c: i for i, c in enumerate(CAUSES)}
    causes = dict(sorted(causes.items(), key=lambda kv: (-kv[1], order.get(kv[0], len(order)), kv[0])))
    processed = sum(int(_num(r.get("frames_processed")) or 0) for r in runs)
    dropped = sum(int(_num(r.get("frames_dropped")) or 0) for r in runs)
    return {
        "runs": n,
        "reached": len(reached),
        "reached_pct": 100.0 * len(reached) / n if n else None,
        "failures": n - len(reached),
        "final_position_error_m": _stats([r.get("final_position_error_m") for r in runs]),
        "final_heading_error_deg": _stats([r.get("final_heading_error_deg") for r in runs]),
        "time_s": _stats([r.get("time_s") for r in reached]),
        "path_ratio": _stats([r.get("path_ratio") for r in reached]),
        "time_ratio": _stats([r.get("time_ratio") for r in reached]),
        "frames_processed": processed,
        "frames_dropped": dropped,
        "dropped_pct": 100.0 * dropped / (processed + dropped) if processed + dropped else None,
        "causes": causes,
        "errors": sum(1 for r in runs if r.get("error")),
        "wall_s": sum(_num(r.get("wall_s")) or 0.0 for r in runs),
    }


def _summary_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, value) rows of a campaign summary, for the terminal table and the page alike."""

    def trio(key: str, scale: float, fmt: str, unit: str) -> str:
        st = s[key]
        if not st["n"]:
            return "-"
        cells = [f"{name} {format(st[name] * scale, fmt):>7}{unit}" for name in ("median", "p95", "max")]
        return "  ".join(f"{c:<18}" for c in cells) + f"  ({st['n']} runs)"

    pct = s["reached_pct"]
    rows = [
        ("runs", str(s["runs"])),
        ("reached", f"{s['reached']}" + ("" if pct is None else f" ({pct:.1f} %)")),
        ("final position error", trio("final_position_error_m", 100.0, ".2f", " cm")),
        ("final heading error", trio("final_heading_error_deg", 1.0, ".3f", "°")),
        ("time (reached)", trio("time_s", 1.0, ".1f", " s")),
        ("path / start distance", trio("path_ratio", 1.0, ".2f", "")),
        ("time / rotate-drive-rotate", trio("time_ratio", 1.0, ".2f", "")),
    ]
    dp = s["dropped_pct"]
    rows.append((
        "frames",
        f"{s['frames_processed']} processed, {s['frames_dropped']} dropped"
        + ("" if dp is None else f" ({dp:.1f} %)"),
    ))
    causes = s["causes"]
    rows.append(("failures", f"{s['failures']}" + (": " + ", ".join(f"{c} {k}" for c, k in causes.items())
                                                 if causes else "")))
    rows.append(("run time (sum)", f"{s['wall_s']:.0f} s"))
    return rows


def format_campaign_summary(summary: dict[str, Any]) -> str:
    """A campaign summary (:func:`campaign_summary`) as an aligned text table."""
    rows = _summary_rows(summary)
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def load_campaign(campaign_dir: str | os.PathLike[str]) -> tuple[dict[str, Any], list[dict[str, Any]], str]:
    """(campaign.json, the runs of runs.jsonl in order, a note) of a campaign folder.

    A last line cut short (a campaign still running, or stopped) is left out and said in the note; any
    other line that is not a JSON object, or a field of the wrong type, is a :class:`CampaignError`
    naming the file, the line and the field.
    """
    d = Path(campaign_dir)
    cj, rj = d / "campaign.json", d / "runs.jsonl"
    if not cj.is_file():
        raise CampaignError(f"{d}: no campaign.json: not a campaign folder")
    try:
        campaign = json.loads(cj.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CampaignError(f"{cj}: not readable JSON: {e}") from None
    if not isinstance(campaign, dict):
        raise CampaignError(f"{cj}: expected a JSON object, got {type(campaign).__name__}")
    for key in ("settings", "summary"):
        if campaign.get(key) is not None and not isinstance(campaign[key], dict):
            got = type(campaign[key]).__name__
            raise CampaignError(f"{cj}: field {key!r}: expected an object, got {got}")
    if not rj.is_file():
        raise CampaignError(f"{d}: no runs.jsonl next to campaign.json")
    try:
        text = rj.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CampaignError(f"{rj}: not readable: {e}") from None
    lines = text.split("\n")
    runs: list[dict[str, Any]] = []
    note = ""
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except ValueError as e:
            if i == len(lines):  # no newline after it: cut short while being written
                note = f"runs.jsonl ends in a line cut short (line {i}): left out"
                continue
            raise CampaignError(f"{rj} line {i}: not JSON: {e}") from None
        if not isinstance(r, dict):
            raise CampaignError(f"{rj} line {i}: expected a JSON object, got {type(r).__name__}")
        _check_run(r, f"{rj} line {i}")
        runs.append(r)
    return campaign, runs, note


def _check_run(r: dict[str, Any], where: str) -> None:
    if not isinstance(r.get("reached"), bool):
        raise CampaignError(f"{where}: field 'reached': expected true or false, got {r.get('reached')!r}")
    for k in _RUN_NUMBERS:
        v = r.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise CampaignError(f"{where}: field {k!r}: expected a number or null, got {v!r}")
    for k in _RUN_TEXTS:
        v = r.get(k)
        if v is not None and not isinstance(v, str):
            raise CampaignError(f"{where}: field {k!r}: expected text or null, got {v!r}")
    start = r.get("start")
    if start is not None and not (
        isinstance(start, list) and len(start) == 3 and all(_num(v) is not None for v in start)
    ):
        raise CampaignError(f"{where}: field 'start': expected [x, y, theta] (m, m, rad), got {start!r}")


def _outcome_map(runs: list[dict[str, Any]], settings: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    tol_cm = (_num(settings.get("pos_tol_m")) or DEFAULT_POS_TOL_M) * 100
    fig, ax = plt.subplots(figsize=(8.5, 7.5))
    cmap = plt.get_cmap("viridis")
    norm = Normalize(0.0, tol_cm)
    placed = [r for r in runs if r.get("start") is not None]
    far = max((math.hypot(r["start"][0], r["start"][1]) for r in placed), default=1.0)
    L = max(0.06 * far, 0.1)  # arrow length, m
    xs, ys, us, vs, colours = [], [], [], [], []
    marks: dict[str, tuple[list[float], list[float]]] = {}
    for r in placed:
        x, y, th = (float(v) for v in r["start"])
        cause = failure_cause(r)
        err = _num(r.get("final_position_error_m"))
        if cause is None:
            colours.append(cmap(norm(min(err * 100, tol_cm))) if err is not None else "tab:green")
        else:
            colours.append("tab:red")
            mx, my = marks.setdefault(cause, ([], []))
            mx.append(x)
            my.append(y)
        xs.append(x)
        ys.append(y)
        us.append(L * math.cos(th))
        vs.append(L * math.sin(th))
    if xs:  # one collection: a campaign of hundreds of starts draws in a moment
        ax.quiver(xs, ys, us, vs, color=colours, angles="xy", scale_units="xy", scale=1.0, width=0.0035,
                  headwidth=3.5, headlength=4, headaxislength=3.5, zorder=2)
    for cause, (mx, my) in marks.items():
        ax.plot(mx, my, _CAUSE_MARKERS.get(cause, "o"), ms=9, mfc="none", mec="tab:red", mew=1.6,
                ls="none", label=f"failed: {cause}", zorder=3)
    for key in ("min_distance_m", "max_distance_m"):
        rad = _num(settings.get(key))
        if rad:
            ax.add_patch(plt.Circle((0, 0), rad, fill=False, ls=":", color="#999999", lw=1))
    ax.annotate("", xy=(0, 2 * L), xytext=(0, 0), arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 2})
    ax.plot([0], [0], "k+", ms=14, mew=2, label="goal (facing +y)")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.8, label=f"final position error of a reached run (cm, ≤ {tol_cm:g})")
    n_fail = sum(1 for r in runs if failure_cause(r) is not None)
    ax.set(xlabel="x (m)", ylabel="y (m)",
           title=f"Outcome map: {len(runs)} starts (arrow: start heading), {n_fail} failed (red)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _error_histograms(runs: list[dict[str, Any]], settings: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.0))
    pos_tol_cm = (_num(settings.get("pos_tol_m")) or DEFAULT_POS_TOL_M) * 100
    head_tol = _num(settings.get("heading_tol_deg")) or DEFAULT_HEADING_TOL_DEG
    panels = (
        ("final_position_error_m", 100.0, "cm", pos_tol_cm, "final position error"),
        ("final_heading_error_deg", 1.0, "°", head_tol, "final heading error"),
    )
    for ax, (key, scale, unit, tol, title) in zip(axes, panels, strict=True):
        cap = 3.0 * tol  # beyond: one overflow bin, so that a failure metres away keeps the scale readable
        ok, bad, over = [], [], 0
        for r in runs:
            v = _num(r.get(key))
            if v is None:
                continue
            v *= scale
            if v > cap:
                over += 1
                continue
            (ok if failure_cause(r) is None else bad).append(v)
        bins = np.linspace(0.0, cap, 31)
        ax.hist([ok, bad], bins=bins, stacked=True, color=["tab:green", "tab:red"],
                label=["reached", "not reached"])
        if over:
            ax.bar(cap * 1.03, over, width=cap / 30, color="tab:red", hatch="//", align="edge",
                   label=f"> {cap:g} {unit}: {over}")
        ax.axvline(tol, color="k", ls="--", lw=1, label=f"tolerance {tol:g} {unit}")
        ax.set(xlabel=f"{title} ({unit})", ylabel="runs", title=title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("Final errors")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _link(target: str | None, campaign_dir: Path, page_dir: Path, text: str) -> str:
    if not target:
        return ""
    p = Path(target)
    p = p if p.is_absolute() else campaign_dir / p
    rel = os.path.relpath(p, page_dir)
    return f'<a href="{html.escape(urllib.parse.quote(rel))}">{html.escape(text)}</a>'


def make_campaign_report(
    campaign_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None
) -> Path:
    """Write ``index.html`` and its figures for a campaign folder (default: into the folder itself);
    returns the page's path. See :func:`load_campaign` for what a folder must hold."""
    campaign_dir = Path(campaign_dir)
    campaign, runs, note = load_campaign(campaign_dir)
    out = Path(out_dir) if out_dir else campaign_dir
    out.mkdir(parents=True, exist_ok=True)
    settings = campaign.get("settings") or {}
    summary = campaign_summary(runs)
    figs = [
        ("campaign_outcome_map.png", "Outcome map: the starts in the goal frame (goal at the origin facing "
         "+y); reached runs coloured by final position error, failures in red, marked by cause"),
        ("campaign_errors.png", "Final position and heading errors of every run, with the tolerances"),
    ]
    _outcome_map(runs, settings, out / figs[0][0])
    _error_histograms(runs, settings, out / figs[1][0])

    def rows_html(rows: list[tuple[str, str]]) -> str:
        return "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)

    set_rows = []
    for k, v in sorted(settings.items(), key=lambda kv: _SETTING_ORDER.get(kv[0], len(_SETTING_ORDER))):
        label, unit = _SETTING_LABELS.get(k, (k.replace("_", " "), ""))
        if k == "clock":
            v = "simulated (lockstep)" if v == "simulated" else ("wall clock" if v == "wall" else v)
        elif isinstance(v, list):
            v = " ".join(map(str, v)) or "none"
        set_rows.append((label, f"{v}{unit}"))
    command = campaign.get("command")

    def t(v: Any, scale: float, fmt: str) -> str:
        x = _num(v)
        return "-" if x is None else format(x * scale, fmt)

    fail_rows = []
    for r in runs:
        cause = failure_cause(r)
        if cause is None:
            continue
        start = r.get("start")
        links = " ".join(x for x in (
            _link(r.get("report"), campaign_dir, out, "report"),
            _link(r.get("log"), campaign_dir, out, "log"),
            _link(r.get("run_dir"), campaign_dir, out, "folder"),
        ) if x) or "(not kept)"
        fail_rows.append(
            f"<tr><td class=n>{html.escape(str(r.get('index', '')))}</td>"
            f"<td class=n>{html.escape(str(r.get('seed', '')))}</td>"
            f"<td>{'-' if not start else html.escape(_pose_text(*(float(v) for v in start)))}</td>"
            f"<td class=n>{t(r.get('distance_m'), 1, '.2f')}</td><td>{html.escape(cause)}</td>"
            f"<td class=n>{t(r.get('final_position_error_m'), 100, '.2f')}</td>"
            f"<td class=n>{t(r.get('final_heading_error_deg'), 1, '.2f')}</td>"
            f"<td class=n>{t(r.get('time_s'), 1, '.1f')}</td><td>{links}</td></tr>"
            f"<tr><td></td><td colspan=8>"
            + (f"<code>{html.escape(r['rerun'])}</code>" if r.get("rerun") else "no rerun command")
            + (f"<br>error: {html.escape(str(r['error']))}" if r.get("error") else "")
            + "</td></tr>"
        )
    failures = (
        '<table class="grid"><tr><th>run</th><th>seed</th><th>start</th><th>distance (m)</th><th>cause</th>'
        "<th>position error (cm)</th><th>heading error (°)</th><th>time (s)</th><th>kept</th></tr>"
        + "".join(fail_rows) + "</table>"
        if fail_rows else "<p>None: every run reached the goal.</p>"
    )
    all_rows = "".join(
        f"<tr><td class=n>{html.escape(str(r.get('index', '')))}</td>"
        f"<td>{'-' if not r.get('start') else html.escape(_pose_text(*(float(v) for v in r['start'])))}</td>"
        f"<td class=n>{t(r.get('distance_m'), 1, '.2f')}</td>"
        f"<td>{'reached' if failure_cause(r) is None else html.escape(str(failure_cause(r)))}</td>"
        f"<td class=n>{t(r.get('final_position_error_m'), 100, '.2f')}</td>"
        f"<td class=n>{t(r.get('final_heading_error_deg'), 1, '.2f')}</td>"
        f"<td class=n>{t(r.get('time_s'), 1, '.1f')}</td><td class=n>{t(r.get('path_ratio'), 1, '.2f')}</td>"
        f"<td class=n>{t(r.get('time_ratio'), 1, '.2f')}</td>"
        f"<td class=n>{t(r.get('frames_processed'), 1, '.0f')}</td>"
        f"<td class=n>{t(r.get('frames_dropped'), 1, '.0f')}</td>"
        f"<td>{_link(r.get('report'), campaign_dir, out, 'report')}</td></tr>"
        for r in runs
    )
    runner = campaign.get("summary")
    runner_html = (
        "<details><summary>the campaign runner's own summary (campaign.json)</summary><table>"
        + rows_html([(str(k), json.dumps(v)) for k, v in runner.items()]) + "</table></details>"
        if runner else ""
    )
    pct = summary["reached_pct"]
    verdict = "-" if pct is None else f"{summary['reached']} of {summary['runs']} reached ({pct:.1f} %)"
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>omniservo campaign — {html.escape(campaign_dir.name)}</title>
<style>{_CSS}</style></head>
<body><h1>omniservo campaign report</h1>
<p>Campaign: <code>{html.escape(str(campaign_dir))}</code> — <b>{html.escape(verdict)}</b></p>
{f"<p>Command: <code>{html.escape(str(command))}</code></p>" if command else ""}
{f"<p>Note: {html.escape(note)}</p>" if note else ""}
<h2>Summary</h2><table>{rows_html(_summary_rows(summary))}</table>
<h2>Settings</h2><table>{rows_html(set_rows)}</table>
{runner_html}
{_figures_html(figs)}
<h2>Failures ({summary['failures']})</h2>
{failures}
<details><summary>every run ({len(runs)})</summary>
<table class="grid"><tr><th>run</th><th>start</th><th>distance (m)</th><th>result</th>
<th>position error (cm)</th><th>heading error (°)</th><th>time (s)</th><th>path ratio</th><th>time ratio</th>
<th>frames</th><th>dropped</th><th></th></tr>{all_rows}</table></details>
</body></html>
"""
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def register_arguments(p) -> None:
    p.add_argument(
        "path",
        metavar="LOG|CAMPAIGN_DIR",
        help="a run's MCAP log (or its run folder), or a campaign folder (campaign.json + runs.jsonl)",
    )
    p.add_argument(
        "--out", help="output folder (default: report/ next to the log; a campaign's own folder)"
    )


def run_command(args) -> int:
    import sys

    from omniservo.recorder import LogError

    path = Path(args.path)
    try:
        if path.is_dir() and (path / "campaign.json").is_file():
            page = make_campaign_report(path, args.out)
            _, runs, _ = load_campaign(path)
            print(format_campaign_summary(campaign_summary(runs)))
        elif path.is_dir():
            if not (path / "run.mcap").is_file():
                raise CampaignError(
                    f"{path}: neither a campaign folder (campaign.json) nor a run folder (run.mcap)"
                )
            page = make_report(path / "run.mcap", args.out)
        else:
            page = make_report(path, args.out)
    except (LogError, CampaignError) as e:
        print(f"omniservo report: {e}", file=sys.stderr)
        return 2
    print(page)
    return 0
