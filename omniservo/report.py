"""``omniservo report LOG``: the paper's figures from a run's log, as PNG files and one HTML page.

Figures (after Mariottini, Prattichizzo, Oriolo, Sec. VI):

* ``fig6_outputs_trajectory.png`` — (a) the outputs y1, y2 (rad) over time, (b) the trajectory in the goal
  frame (ground truth when the log has it, i.e. in SIL; the base's odometry mapped to the goal frame
  through the start pose, always);
* ``fig7_velocities.png`` — (a) u1 (m/s) and (b) u2 (rad/s): what the controller asked and what the
  driver sent (after the base's limits);
* ``fig8_step2.png`` — (a) s(t) (rad on the sphere) during step 2, (b) the trajectory of step 2;
* ``fig9_experiment.png`` — (a) y1, y2 in degrees with the phases shaded, (b) s in pixels;
* ``fig11_feature_motion.png`` — the motion of the matched features over the goal image, from their first
  position (circle) to the goal's (cross).

All times are seconds from the first controller state. Plots use matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import html
import json
import math
import os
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

    facts = _facts(log, states, meas, gt)
    summary_path = log_path.parent / "summary.json"
    if summary_path.is_file():
        try:
            facts["summary"] = json.loads(summary_path.read_text())
        except ValueError:
            pass
    page = out / "index.html"
    page.write_text(_html(log_path, figs, facts), encoding="utf-8")
    return page


def _facts(log: LogContents, states, meas, gt) -> dict[str, Any]:
    f: dict[str, Any] = {
        "topics": log.topics,
        "truncated": log.truncated,
        "metadata": log.metadata.get("run", {}),
    }
    if gt:
        g = gt[-1]
        f["final_pose"] = [g.x, g.y, g.theta]
        f["final_position_error_m"] = math.hypot(g.x, g.y)
        f["final_heading_error_deg"] = abs(
            math.degrees(math.atan2(math.sin(g.theta - math.pi / 2), math.cos(g.theta - math.pi / 2)))
        )
    if states:
        f["final_phase"] = states[-1].phase
        f["duration_s"] = (states[-1].stamp - states[0].stamp) * 1e-9
    if meas:
        lat = np.array([m.latency_s for m in meas])
        f["frames_measured"] = len(meas)
        f["vision_latency_median_s"] = float(np.median(lat))
        q: dict[str, int] = {}
        for m in meas:
            q[m.quality] = q.get(m.quality, 0) + 1
        f["qualities"] = q
    return f


def _html(log_path: Path, figs: list[tuple[str, str]], facts: dict[str, Any]) -> str:
    rows = []
    for k, v in facts.items():
        if k == "summary":
            continue
        if isinstance(v, float):
            v = f"{v:.5g}"
        rows.append(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>")
    summary = facts.get("summary")
    if summary:
        for k in (
            "reached",
            "final_position_error_m",
            "final_heading_error_rad",
            "time_s",
            "path_length_m",
            "frames_processed",
            "frames_dropped",
            "commands_sent",
        ):
            if k in summary:
                v = summary[k]
                rows.append(
                    f"<tr><th>{k}</th><td>{html.escape(f'{v:.5g}' if isinstance(v, float) else str(v))}"
                    "</td></tr>"
                )
    imgs = "\n".join(
        f'<figure><img src="{html.escape(n)}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}'
        "</figcaption></figure>"
        for n, c in figs
    )
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>omniservo report — {html.escape(log_path.name)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1200px}} img{{max-width:100%}}
th{{text-align:left;padding-right:1em}} figure{{margin:1.5em 0}}</style></head>
<body><h1>omniservo run report</h1><p>Log: <code>{html.escape(str(log_path))}</code></p>
<table>{"".join(rows)}</table>
{imgs}
</body></html>
"""


def register_arguments(p) -> None:
    p.add_argument("log", help="the run's MCAP log")
    p.add_argument("--out", help="output folder (default: report/ next to the log)")


def run_command(args) -> int:
    import sys

    from omniservo.recorder import LogError

    try:
        page = make_report(args.log, args.out)
    except LogError as e:
        print(f"omniservo report: {e}", file=sys.stderr)
        return 2
    print(page)
    return 0
