"""Vision pipeline benchmark: per-stage latency on one core, features per frame, accuracy, detectors.

    python benchmarks/vision.py [--frames 150] [--sizes 640,1280] [--no-detectors]

Renders a drive toward the goal with the fake omnicamera (the paper_section6 hall, sensor noise 2 grey
levels), feeds the frames to the pipeline one by one (rendering is not timed), and prints, per image size:
the latency of each stage (track, match, estimate, total; median and 95th percentile), the features
tracked and inliers per frame, how often the pipeline went back to matching against the goal, and the
y1/y2 errors against the true poses. A second table compares the detectors (ORB, AKAZE, SIFT) on single
frames (detect + match + estimate from scratch) at fixed poses 0.3-4 m from the goal.

Stage times are the CPU time of the pipeline's thread (what one free core needs per frame);
"total (wall)" is the wall-clock time, which grows when other processes share the machine (the load
average is printed with the results). A re-match against the goal that the pipeline defers (it has
enough tracks to measure the frame) runs between frames on its worker thread, as in the vision process:
its wall time is the "deferred re-match" row, outside every frame's latency. The detector table gives
CPU times too.

OpenCV and the BLAS run on one thread (cv2.setNumThreads(1), *_NUM_THREADS=1).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from omniservo.paths import resolve_config  # noqa: E402
from vision.camera import load_calibration  # noqa: E402
from vision.features import FeatureConfig  # noqa: E402
from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline  # noqa: E402

GOAL = (0.0, 0.0, math.pi / 2)
CAMERAS = {640: "sim_paraboloid_640", 1280: "sim_paraboloid_1280"}


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def true_outputs(x: float, y: float, th: float) -> tuple[float, float]:
    y2 = math.atan2(x, y)
    return wrap(y2 + th - math.pi / 2), y2


def drive(n: int) -> list[tuple[float, float, float]]:
    """A drive from 3.2 m to 0.4 m from the goal, turning by 1.6 rad on the way (about 15 Hz frames)."""
    out = []
    for k in range(n):
        u = k / max(n - 1, 1)
        r = 3.2 - 2.8 * u
        a = 0.9 + 1.2 * u
        out.append((r * math.cos(a), r * math.sin(a), -0.6 + 1.6 * u + 0.15 * math.sin(6 * u)))
    return out


def sim(camera_name: str):
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import load_scenario

    scenario = load_scenario("paper_section6")
    path = resolve_config(camera_name, "cameras")
    return load_calibration(path), OmniRenderer(str(path), scenario.scene(), noise_std=2.0, seed=11)


def pct(x, q):
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def run_sequence(size: int, n: int) -> dict:
    camera, renderer = sim(CAMERAS[size])
    poses = drive(n)
    print(f"  {size}: rendering {n} frames ...", file=sys.stderr, flush=True)
    frames = [renderer.render(p, frame_index=k) for k, p in enumerate(poses)]
    goal_img = renderer.render(GOAL)
    t0 = time.perf_counter()
    goal = GoalImage.from_image(goal_img, camera)
    t_goal = time.perf_counter() - t0
    pipe = VisionPipeline(camera, goal)
    pipe.clock = time.thread_time  # stage times in CPU seconds of this thread
    pipe.process(frames[0], 0)  # warm-up (first call allocates)
    pipe.reset()
    rows = []
    deferred: list[float] = []
    for k, (img, pose) in enumerate(zip(frames, poses, strict=True)):
        w0 = time.perf_counter()
        m = pipe.process(img, k)
        m.timings_s["total (wall)"] = time.perf_counter() - w0
        w1 = time.perf_counter()
        if pipe.start_background():  # as the vision process does: between frames, on a worker thread
            pipe.wait_background()
            deferred.append(time.perf_counter() - w1)
        y1t, y2t = true_outputs(*pose)
        e = (abs(wrap(m.y1 - y1t)), abs(wrap(m.y2 - y2t))) if math.isfinite(m.y1) else (math.nan, math.nan)
        rows.append((m.timings_s, m.n_tracks, m.inliers, m.redetected, m.quality, e, math.hypot(*pose[:2])))
        if (k + 1) % 50 == 0:
            print(f"  {size}: {k + 1}/{n} frames", file=sys.stderr, flush=True)
    pipe.close()
    return {"rows": rows, "goal_features": len(goal), "t_goal": t_goal, "redetections": pipe.redetections,
            "deferred": deferred}


def sequence_table(results: dict[int, dict]) -> str:
    lines = ["| image | stage | median ms | p95 ms | max ms |", "|---|---|---|---|---|"]
    for size, res in results.items():
        for stage in ("track", "match", "estimate", "total", "total (wall)"):
            v = [r[0][stage] * 1e3 for r in res["rows"]]
            h = f"{size}×{size * 3 // 4}"
            lines.append(f"| {h} | {stage} | {np.median(v):.1f} | {pct(v, 95):.1f} | {max(v):.1f} |")
        v = [x * 1e3 for x in res["deferred"]]
        if v:
            lines.append(f"| {h} | deferred re-match (worker, wall; {len(v)} frames) | {np.median(v):.1f} "
                         f"| {pct(v, 95):.1f} | {max(v):.1f} |")
    lines.append("")
    lines.append("| image | frames | goal features | tracked / frame (median, min) "
                 "| inliers / frame (median, min) | goal matching (frames) | good frames "
                 "| median \\|y1\\|, \\|y2\\| error (deg, good, d ≥ 1 m) | same, 0.3–1 m |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for size, res in results.items():
        rows = res["rows"]
        tr = [r[1] for r in rows]
        inl = [r[2] for r in rows]
        good = [r for r in rows if r[4] == "good"]

        def med(rs):
            if not rs:
                return "n/a"
            return (f"{math.degrees(np.nanmedian([r[5][0] for r in rs])):.2f}, "
                    f"{math.degrees(np.nanmedian([r[5][1] for r in rs])):.2f}")

        far = [r for r in good if r[6] >= 1.0]
        near = [r for r in good if 0.3 <= r[6] < 1.0]
        lines.append(
            f"| {size}×{size * 3 // 4} | {len(rows)} | {res['goal_features']} | "
            f"{np.median(tr):.0f}, {min(tr)} | {np.median(inl):.0f}, {min(inl)} | {res['redetections']} | "
            f"{len(good)}/{len(rows)} | {med(far)} | {med(near)} |")
    return "\n".join(lines)


def detector_table(n_per_distance: int = 4) -> str:
    camera, renderer = sim(CAMERAS[640])
    goal_img = renderer.render(GOAL)
    rng = np.random.default_rng(5)
    cases = []
    for d in (0.3, 0.5, 1.0, 2.0, 3.0, 4.0):
        for _ in range(n_per_distance):
            a, th = rng.uniform(-math.pi, math.pi, 2)
            pose = (d * math.cos(a), d * math.sin(a), float(th))
            cases.append((pose, renderer.render(pose, frame_index=len(cases))))
    lines = ["| detector | goal detect ms | frame (detect+match+estimate) median ms | matches / frame | "
             "inlier ratio | median \\|y\\| error deg (d ≥ 1 m) | (0.3–1 m) | worst deg |",
             "|---|---|---|---|---|---|---|---|"]
    for det in ("orb", "akaze", "sift"):
        print(f"  detectors: {det} ...", file=sys.stderr, flush=True)
        cfg = PipelineConfig(features=FeatureConfig(detector=det))
        t0 = time.thread_time()
        goal = GoalImage.from_image(goal_img, camera, cfg)
        t_goal = time.thread_time() - t0
        times, matches, ratio, far, near = [], [], [], [], []
        for pose, img in cases:
            pipe = VisionPipeline(camera, goal, cfg)
            pipe.clock = time.thread_time
            m = pipe.process(img, 0)
            times.append(m.timings_s["total"] * 1e3)
            matches.append(m.n_tracks)
            ratio.append(m.inliers / max(m.n_tracks, 1))
            y1t, y2t = true_outputs(*pose)
            e = max(abs(wrap(m.y1 - y1t)), abs(wrap(m.y2 - y2t))) if math.isfinite(m.y1) else math.pi
            (far if math.hypot(*pose[:2]) >= 1.0 else near).append(math.degrees(e))
        lines.append(f"| {det} | {t_goal * 1e3:.0f} | {np.median(times):.1f} | {np.median(matches):.0f} | "
                     f"{np.median(ratio):.2f} | {np.median(far):.2f} | {np.median(near):.2f} | "
                     f"{max(far + near):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--sizes", default="640,1280")
    ap.add_argument("--no-detectors", action="store_true")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"vision pipeline benchmark: {args.frames} frames per size, one thread, OpenCV {cv2.__version__}, "
          f"load average {load:.2f} on {os.cpu_count()} cores", flush=True)
    results = {s: run_sequence(s, args.frames) for s in sizes}
    print()
    print(sequence_table(results))
    if not args.no_detectors:
        print()
        print(detector_table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
