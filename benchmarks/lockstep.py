"""Lockstep SIL: speed of one run, throughput of parallel runs, and agreement with real-time runs.

    python benchmarks/lockstep.py speed [--base pioneer] [--start X Y THETA] [--rate 15]
    python benchmarks/lockstep.py throughput [--starts 8] [--jobs 1 2]
    python benchmarks/lockstep.py agreement [--starts paper behind_goal far_corner]

``speed``: one lockstep run on one core (OpenCV on one thread, as the run sets it): simulated seconds
per CPU second and per wall second, the CPU of each simulated process per frame, and the bound that the
render and the vision alone put on it (their CPU per frame × the frame rate).
``throughput``: the same short campaign (``omniservo study sil``) with 1 and with 2 jobs: runs per
minute, and whether the records are identical (they must be).
``agreement``: lockstep and real time (``omniservo sim``) from the same starts: final position and
time of each.

Results go in docs/benchmarks.md ("Lockstep SIL").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STARTS = {  # the scenarios' own starts, and the issue's example
    "paper": ("paper_section6", None),
    "behind_goal": ("behind_goal", None),
    "far_corner": ("far_corner", None),
    "example": ("paper_section6", (2.5, 1.0, 2.0)),
}


def speed(args) -> None:
    from omniservo.lockstep.run import LockstepOptions, LockstepRun

    start = tuple(args.start) if args.start else None
    opts = LockstepOptions(scenario=args.scenario, base=args.base, start=start, report=False,
                           frame_rate=args.rate, out_dir=tempfile.mkdtemp(prefix="lockstep_speed_"))
    run = LockstepRun(opts)
    run.sched.profile = True
    run.prepare()
    c0, w0 = time.process_time(), time.perf_counter()
    s = run.run()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    sim = s["sim_time_s"]
    frames = max(1, s["frames_rendered"])
    rate = args.rate or run.scenario.frame_rate
    print(f"lockstep run: {args.scenario} on the {args.base} fake, start {run.start}, {rate:g} Hz, "
          f"{'reached' if s['reached'] else 'NOT reached'} ({s['final_position_error_m'] * 100:.2f} cm)")
    print()
    print("| | value |")
    print("|---|---|")
    print(f"| simulated time | {sim:.1f} s |")
    print(f"| wall time (the whole run, set-up and the end included) | {wall:.1f} s |")
    print(f"| CPU time | {cpu:.1f} s |")
    print(f"| **simulated / wall** | **{sim / wall:.2f}x real time** |")
    print(f"| simulated / CPU | {sim / cpu:.2f}x |")
    per = {p.name: p.cpu_s for p in run.sched.processes}
    total_ev = sum(per.values())
    print(f"| frames rendered / processed | {s['frames_rendered']} / {s['frames_processed']} |")
    print()
    print("| simulated process | CPU s | ms per frame | share |")
    print("|---|---|---|---|")
    for name, c in sorted(per.items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {c:.2f} | {1000 * c / frames:.1f} | {100 * c / cpu:.0f} % |")
    other = cpu - total_ev
    print(f"| set-up, recorder, scheduler, the rest | {other:.2f} | {1000 * other / frames:.1f} | "
          f"{100 * other / cpu:.0f} % |")
    cam, vis = per.get("camera", 0.0), per.get("vision", 0.0)
    bound = 1.0 / ((cam + vis) / frames * rate)
    print()
    print(f"bound from render + vision alone: {1000 * (cam + vis) / frames:.1f} ms a frame x {rate:g} Hz "
          f"-> {bound:.2f}x real time; this run: {sim / cpu:.2f}x on CPU ({100 * (sim / cpu) / bound:.0f} % "
          f"of the bound)")


def _campaign(out: Path, starts: int, jobs: int, seed: int) -> tuple[float, list[dict]]:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omniservo", "study", "sil", "--starts", str(starts), "--seed",
                    str(seed), "--max-distance", "3", "--jobs", str(jobs), "--keep-logs", "none", "--out",
                    str(out)], check=False, cwd=ROOT, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    return wall, recs


def throughput(args) -> None:
    base = Path(tempfile.mkdtemp(prefix="lockstep_tp_"))
    rows = []
    ref = None
    for jobs in args.jobs:
        wall, recs = _campaign(base / f"j{jobs}", args.starts, jobs, args.seed)
        same = [{k: v for k, v in r.items() if k != "wall_s"} for r in recs]
        if ref is None:
            ref = same
        rows.append((jobs, wall, len(recs), sum(r["reached"] for r in recs), same == ref))
    print(f"campaign of {args.starts} starts (seed {args.seed}, 0.3-3 m), wall time per number of jobs")
    print()
    print("| jobs | wall s | runs/min | reached | records identical to 1 job | speed-up |")
    print("|---|---|---|---|---|---|")
    for jobs, wall, n, ok, same in rows:
        print(f"| {jobs} | {wall:.1f} | {60 * n / wall:.2f} | {ok}/{n} | {'yes' if same else 'NO'} | "
              f"{rows[0][1] / wall:.2f}x |")


def agreement(args) -> None:
    rows = []
    for name in args.starts:
        scenario, start = STARTS[name]
        out = {}
        for mode in ("lockstep", "real time"):
            d = tempfile.mkdtemp(prefix="lockstep_agree_")
            cmd = [sys.executable, "-m", "omniservo", "sim", "--scenario", scenario, "--json", "--no-report",
                   "--out", d]
            if start:
                cmd += ["--start", *map(repr, start)]
            if mode == "lockstep":
                cmd.append("--lockstep")
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            out[mode] = json.loads(p.stdout)
        a, b = out["lockstep"], out["real time"]
        pa, pb = a["final_pose"], b["final_pose"]
        d = math.hypot(pa[0] - pb[0], pa[1] - pb[1]) if pa and pb else math.nan
        rows.append((name, a, b, d))
    print("| start | lockstep: error, time | real time: error, time | final positions apart | time apart |")
    print("|---|---|---|---|---|")
    for name, a, b, d in rows:
        dt = abs(a["time_s"] - b["time_s"]) / b["time_s"] * 100
        print(f"| {name} | {a['final_position_error_m'] * 100:.2f} cm, {a['time_s']:.1f} s | "
              f"{b['final_position_error_m'] * 100:.2f} cm, {b['time_s']:.1f} s | {d * 100:.2f} cm | "
              f"{dt:.1f} % |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--scenario", default="paper_section6")
    s.add_argument("--base", default="pioneer", choices=("pioneer", "mavlink"))
    s.add_argument("--start", type=float, nargs=3)
    s.add_argument("--rate", type=float, default=None, help="frame rate, Hz (default: the scenario's)")
    s.set_defaults(func=speed)
    t = sub.add_parser("throughput")
    t.add_argument("--starts", type=int, default=8)
    t.add_argument("--seed", type=int, default=3)
    t.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    t.set_defaults(func=throughput)
    a = sub.add_parser("agreement")
    a.add_argument("--starts", nargs="+", default=["paper", "behind_goal", "example"], choices=tuple(STARTS))
    a.set_defaults(func=agreement)
    args = p.parse_args()
    import cv2

    cv2.setNumThreads(1)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
