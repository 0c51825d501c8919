"""The studies: Section VI of the paper (figures like its Figs. 6-8) and convergence over random starts."""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import ControllerConfig, SpeedLimits, limits_from_base, load_controller_config
from omniservo.study.sim import RunResult, SimConfig, make_model, random_starts, run

#: Pioneer 3-DX limits (config/bases/pioneer3dx.yaml: 0.75 m/s, 100 deg/s, 0.3 m/s^2, 100 deg/s^2)
PIONEER = SpeedLimits(max_v=0.75, max_w=math.radians(100.0), max_acc_v=0.3, max_acc_w=math.radians(100.0))


def base_limits(base: str | None) -> SpeedLimits:
    """The limits of a base configuration (name or path); PIONEER when ``base`` is None."""
    return PIONEER if base is None else limits_from_base(base)
PAPER_START = (math.sqrt(2.0), math.sqrt(2.0), math.pi / 2.0)


def paper_config() -> ControllerConfig:
    """The paper's Sec. VI parameters: k1 0.4, k2 3, 17/19, d_hat0 4 m, step 1 to a tight y1 tolerance."""
    cfg = load_controller_config("paper")
    return ControllerConfig(**{**cfg.__dict__, "tau_v_deg": 1e-4, "limits": None})


def _key_numbers(r: RunResult) -> dict[str, float]:
    s = r.series
    t = np.asarray(s["t"])
    ph = np.asarray(s["phase"])
    y2 = np.asarray(s["y2"], dtype=float)
    d = np.asarray(s["d"])
    dh = np.asarray(s["d_hat"])
    step2 = np.flatnonzero(ph == "step2")
    i2 = int(step2[0]) if step2.size else len(t) - 1
    # y2 "reaches 0" (finite time): its first zero crossing, or |y2| < 1e-9 rad (either half of the axis)
    y2h = np.where(np.abs(y2) > math.pi / 2, y2 - np.sign(y2) * math.pi, y2)
    cross = np.flatnonzero((np.sign(y2h[1:]) != np.sign(y2h[:-1])) | (np.abs(y2h[1:]) < 1e-9)) + 1
    first = cross[:1]
    return {
        "t_y2_zero_s": float(t[first[0]]) if first.size else math.nan,
        "d_end_step1_m": float(d[i2]),
        "d_hat_end_step1_m": float(dh[i2]),
        "t_end_step1_s": float(t[i2]),
        "peak_u1_mps": float(r.peak_u1),
        "peak_u2_radps": float(r.peak_u2),
        "final_position_error_m": float(r.final_position_error_m),
        "final_heading_error_deg": math.degrees(r.final_heading_error_rad),
        "path_length_m": float(r.path_length_m),
        "time_s": float(r.time_s),
    }


def study_paper(out: Path, measurement: str = "exact", seed: int = 0,
                base: str | None = None) -> dict[str, dict[str, float]]:
    """Run the paper's start in ``paper`` mode (no limits) and ``robust`` mode (Pioneer limits); write
    ``paper_outputs.png`` (Fig. 6a), ``paper_trajectory.png`` (Figs. 6b, 8b), ``paper_inputs.png``
    (Fig. 7) and ``paper_s.png`` (Fig. 8a) into ``out``; return the key numbers of both runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fine = SimConfig(measurement=measurement, meas_rate=500.0, latency=0.0, dt=0.002, t_max=80.0,
                     record=True)
    robot = SimConfig(measurement=measurement, t_max=120.0, record=True)
    runs = {
        "paper": run(PAPER_START, paper_config(), fine, seed=seed),
        "robust": run(PAPER_START, load_controller_config("robust", limits=base_limits(base)), robot,
                      seed=seed),
    }
    nums = {k: _key_numbers(r) for k, r in runs.items()}
    colors = {"paper": "tab:blue", "robust": "tab:orange"}

    def series(k: str, name: str) -> np.ndarray:
        return np.asarray(runs[k].series[name], dtype=float)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, k in zip(axes, runs, strict=True):
        ax.plot(series(k, "t"), np.degrees(series(k, "y1")), label="y1")
        ax.plot(series(k, "t"), np.degrees(series(k, "y2")), label="y2")
        ax.set_title(f"{k} mode: outputs (Fig. 6a)")
        ax.set_xlabel("t [s]")
        ax.grid(True)
        ax.legend()
    axes[0].set_ylabel("deg")
    fig.tight_layout()
    fig.savefig(out / "paper_outputs.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 6))
    for k in runs:
        ax.plot(series(k, "x"), series(k, "y"), color=colors[k], label=f"{k} mode")
    ax.plot([PAPER_START[0]], [PAPER_START[1]], "ko", label="start")
    ax.plot([0], [0], "k^", label="goal (heading +y)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("trajectories (Figs. 6b, 8b)")
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "paper_trajectory.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex="col")
    for j, k in enumerate(runs):
        axes[0, j].plot(series(k, "t"), series(k, "u1"), color=colors[k])
        axes[0, j].set_ylabel("u1 [m/s]")
        axes[0, j].set_title(f"{k} mode: inputs (Fig. 7)")
        axes[1, j].plot(series(k, "t"), series(k, "u2"), color=colors[k])
        axes[1, j].set_ylabel("u2 [rad/s]")
        axes[1, j].set_xlabel("t [s]")
        for a in axes[:, j]:
            a.grid(True)
    fig.tight_layout()
    fig.savefig(out / "paper_inputs.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for k in runs:
        ph = np.asarray(runs[k].series["phase"])
        m = ph == "step2"
        t = series(k, "t")
        if m.any():
            ax.semilogy(t[m] - t[m][0], np.maximum(series(k, "s")[m], 1e-6), color=colors[k],
                        label=f"{k} mode")
    ax.set_xlabel("t since the start of step 2 [s]")
    ax.set_ylabel("s [rad]")
    ax.set_title("mean arc length s in step 2 (Fig. 8a)")
    ax.grid(True, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "paper_s.png", dpi=110)
    plt.close(fig)
    return nums


_LAST = [0.0]


def _progress(i: int, n: int, ok: int, t0: float) -> None:
    if i < n and time.time() - _LAST[0] < 0.5:
        return
    _LAST[0] = time.time()
    w = 30
    f = int(w * i / max(n, 1))
    el = time.time() - t0
    eta = el / i * (n - i) if i else 0.0
    bar = "#" * f + "." * (w - f)
    sys.stderr.write(f"\r[{bar}] {i}/{n}  ok {ok}  fail {i - ok}  {el:5.1f}s  eta {eta:5.1f}s")
    if i == n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _one(args: tuple) -> dict[str, Any]:
    start, cfg, sim, seed = args
    return run(start, cfg, sim, seed=seed, model=_MODEL.get("m")).to_json()


_MODEL: dict[str, Any] = {}


def _init(sim: SimConfig, seed: int) -> None:
    _MODEL["m"] = make_model(sim, seed)


def study_convergence(
    starts: int,
    seed: int,
    mode: str = "robust",
    d_min: float = 0.3,
    d_max: float = 5.0,
    noise_px: float = 0.5,
    measurement: str = "vision",
    jobs: int = 1,
    progress: bool = True,
    config: str | None = None,
    landmarks: int = 30,
    t_max: float = 120.0,
    base: str | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run ``starts`` random starts with a base's limits (default Pioneer 3-DX); returns (per-start
    records, summary)."""
    cfg = load_controller_config(config or mode, limits=base_limits(base))
    if cfg.mode != mode:
        raise ValueError(f"--config {config!r} is a {cfg.mode!r} configuration, not {mode!r}")
    if cfg.d_hat0 <= d_max:
        # Prop. 1 needs d_hat0 > d0: the paper's 4 m (Sec. VI) is below the farthest starts here
        cfg = replace(cfg, d_hat0=2.0 * d_max)
    sim = SimConfig(measurement=measurement, noise_px=noise_px, n_landmarks=landmarks, t_max=t_max)
    pts = random_starts(starts, seed, d_min, d_max)
    work = [(p, cfg, sim, seed) for p in pts]
    recs: list[dict[str, Any]] = []
    t0 = time.time()
    if jobs > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(jobs, initializer=_init, initargs=(sim, seed)) as pool:
            for r in pool.imap(_one, work, chunksize=4):
                recs.append(r)
                if progress:
                    _progress(len(recs), starts, sum(x["success"] for x in recs), t0)
    else:
        _init(sim, seed)
        for w in work:
            recs.append(_one(w))
            if progress:
                _progress(len(recs), starts, sum(x["success"] for x in recs), t0)
    return recs, summarize(recs, mode, seed, noise_px, measurement, d_min, d_max)


def summarize(recs: list[dict[str, Any]], mode: str, seed: int, noise_px: float, measurement: str,
              d_min: float, d_max: float) -> dict[str, Any]:
    """The summary object of a convergence study."""
    n = len(recs)
    d0 = np.array([math.hypot(r["start"][0], r["start"][1]) for r in recs])
    ok = np.array([r["success"] for r in recs], dtype=bool)
    pos = np.array([r["final_position_error_m"] for r in recs])
    head = np.degrees([r["final_heading_error_rad"] for r in recs])
    path = np.array([r["path_length_m"] for r in recs]) / d0
    ratio = np.array([r["max_distance_ratio"] for r in recs])
    tm = np.array([r["time_s"] for r in recs])

    def q(a: np.ndarray, p: float) -> float:
        a = a[np.isfinite(a)]
        return float(np.percentile(a, p)) if a.size else math.nan

    return {
        "summary": True, "mode": mode, "measurement": measurement, "noise_px": noise_px, "seed": seed,
        "starts": n, "distance_range_m": [d_min, d_max], "success_rate": float(ok.mean()) if n else math.nan,
        "failures": int(n - ok.sum()),
        "blow_up_rate": float(np.mean([r["blew_up"] for r in recs])) if n else math.nan,
        "final_position_error_m": {"median": q(pos, 50), "p95": q(pos, 95), "max": q(pos, 100)},
        "final_heading_error_deg": {"median": q(head, 50), "p95": q(head, 95), "max": q(head, 100)},
        "time_s": {"median": q(tm, 50), "p95": q(tm, 95), "max": q(tm, 100)},
        "path_ratio": {"median": q(path, 50), "p95": q(path, 95), "max": q(path, 100)},
        "max_distance_ratio": {"median": q(ratio, 50), "p95": q(ratio, 95), "max": q(ratio, 100)},
        "peak_u1_mps": max((r["peak_u1"] for r in recs), default=math.nan),
        "peak_u2_radps": max((r["peak_u2"] for r in recs), default=math.nan),
    }


def summary_table(summ: dict[str, Any]) -> str:
    """A Markdown table of a summary."""
    rows = [
        ("success (≤ 1 cm, ≤ 0.5°, done)", f"{100 * summ['success_rate']:.1f} % "
                    f"({summ['starts'] - summ['failures']}/{summ['starts']})"),
        ("blow-ups (> 10 x start distance)", f"{100 * summ['blow_up_rate']:.1f} %"),
    ]
    for key, label, fmt in (
        ("final_position_error_m", "final position error (m)", "{:.4f}"),
        ("final_heading_error_deg", "final heading error (deg)", "{:.3f}"),
        ("time_s", "time (s)", "{:.1f}"),
        ("path_ratio", "path length / start distance", "{:.2f}"),
        ("max_distance_ratio", "max distance / start distance", "{:.2f}"),
    ):
        v = summ[key]
        rows.append((label, " / ".join(fmt.format(v[p]) for p in ("median", "p95", "max"))))
    rows.append(("peak u1 (m/s), peak u2 (rad/s)", f"{summ['peak_u1_mps']:.3f}, {summ['peak_u2_radps']:.3f}"))
    head = (f"mode {summ['mode']}, {summ['measurement']} measurements, noise {summ['noise_px']} px, "
            f"{summ['starts']} starts {summ['distance_range_m'][0]}-{summ['distance_range_m'][1]} m, "
            f"seed {summ['seed']}")
    lines = [head, "", "| quantity | median / p95 / max |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


def outcome_map(recs: list[dict[str, Any]], path: Path, title: str) -> None:
    """PNG map of outcomes over start positions; arrows = start heading. Green: success; orange: failed
    (not within 1 cm / 0.5 deg, or not done in time); red: blew up (> 10 x the start distance)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 7))
    for r in recs:
        x, y, th = r["start"]
        c = "tab:green" if r["success"] else ("tab:red" if r.get("blew_up") else "tab:orange")
        ax.arrow(x, y, 0.18 * math.cos(th), 0.18 * math.sin(th), color=c, width=0.01, head_width=0.07,
                 length_includes_head=True, alpha=0.8)
    ax.plot([0], [0], "k^", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
