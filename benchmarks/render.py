"""Frames per second of the fake omnicamera on ONE core, at 640×480 and 1280×960.

Usage: ``python benchmarks/render.py [--frames N] [--scenario NAME ...] [--save DIR]``

Renders N frames along a path through each scenario (the pose changes every frame, so nothing is
cached between frames) for each camera, clean and with the image effects on (noise σ = 2, blur
σ = 0.7 px, exposure jitter 5 %). Prints one table: the median wall time per frame, the CPU time per
frame (the single-core cost, less sensitive to other processes on the machine), the frame rates from
both, and the share of each stage (ray-scene intersection, texture sampling, the rest). The targets
are ≥ 30 fps at 640×480 and ≥ 15 fps at 1280×960.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim_hw.omnicam import OmniRenderer  # noqa: E402
from sim_hw.scenario import load_scenario, resolve  # noqa: E402

CAMERAS = [("sim_paraboloid_640", 30.0), ("sim_paraboloid_1280", 15.0)]


def path_poses(scene, start, n):
    """n poses from the start towards the goal and around it, turning, all on free floor."""
    out = []
    x0, y0, th0 = start
    for k in range(n):
        s = k / max(1, n - 1)
        x, y = x0 * (1 - s) + 0.3 * math.sin(5 * s), y0 * (1 - s) + 0.3 * math.cos(3 * s)
        if not scene.contains_free(x, y, 0.2):
            x, y = x0, y0
        out.append((x, y, th0 + 2.5 * s))
    return out


def measure(renderer, poses):
    wall, cpu, tr, sa = [], [], [], []
    renderer.render(poses[0])  # warm-up
    orig_trace, orig_sample = renderer._trace, renderer._sample
    acc = {"trace": 0.0, "sample": 0.0}

    def timed(name, fn):
        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[name] += time.perf_counter() - t

        return wrapper

    renderer._trace, renderer._sample = timed("trace", orig_trace), timed("sample", orig_sample)
    try:
        for k, p in enumerate(poses):
            acc["trace"] = acc["sample"] = 0.0
            t0, c0 = time.perf_counter(), time.process_time()
            renderer.render(p, frame_index=k)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            tr.append(acc["trace"])
            sa.append(acc["sample"])
    finally:
        del renderer._trace, renderer._sample
    w, c = statistics.median(wall), statistics.median(cpu)
    t, s = statistics.median(tr), statistics.median(sa)
    return w, c, t / w, s / w


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per row (default 60)")
    ap.add_argument("--scenario", nargs="+", default=["paper_section6", "far_corner"])
    ap.add_argument("--save", metavar="DIR", help="also write the first frame of each row as a PNG into DIR")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    print(
        f"one core: cv2 threads {cv2.getNumThreads()}, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs",
        flush=True,
    )
    rows = []
    for name in args.scenario:
        sc = load_scenario(name)
        t0 = time.perf_counter()
        scene = sc.scene()
        t_scene = time.perf_counter() - t0
        print(
            f"scenario {name}: scene built in {t_scene:.2f} s ({len(scene.boxes)} boxes, "
            f"{len(scene.cylinders)} cylinders, atlas {scene.mip_atlas.shape[1]}x{scene.mip_atlas.shape[0]})",
            flush=True,
        )
        poses = path_poses(scene, sc.start, args.frames)
        for cam, target in CAMERAS:
            t0 = time.perf_counter()
            clean = OmniRenderer(resolve(cam, "cameras"), scene)
            t_init = time.perf_counter() - t0
            fx = OmniRenderer(
                clean.camera, scene, noise_std=2.0, blur_sigma=0.7, exposure_jitter=0.05, seed=1
            )
            for label, r in (("clean", clean), ("effects", fx)):
                print(f"  {cam} {label}: {args.frames} frames ...", flush=True)
                w, c, ft, fs = measure(r, poses)
                if args.save:
                    Path(args.save).mkdir(parents=True, exist_ok=True)
                    out = Path(args.save) / f"{name}_{r.camera.width}x{r.camera.height}_{label}.png"
                    cv2.imwrite(str(out), r.render(poses[0], frame_index=0))
                    print(f"    wrote {out}", flush=True)
                rows.append(
                    (name, f"{r.camera.width}x{r.camera.height}", label, t_init, w, c, ft, fs, target)
                )
    print()
    hdr = (
        f"{'scenario':<15} {'image':<9} {'variant':<8} {'init s':>6} {'wall ms':>8} {'cpu ms':>7} "
        f"{'fps wall':>8} {'fps cpu':>8} {'trace':>6} {'sample':>6} {'target':>6}  ok"
    )
    print(hdr)
    print("-" * len(hdr))
    for name, size, label, ti, w, c, ft, fs, target in rows:
        ok = "yes" if 1 / c >= target else "NO"
        print(
            f"{name:<15} {size:<9} {label:<8} {ti:6.2f} {1000 * w:8.1f} {1000 * c:7.1f} {1 / w:8.1f} "
            f"{1 / c:8.1f} {100 * ft:5.0f}% {100 * fs:5.0f}% {target:6.0f}  {ok}"
        )
    print(
        "\nfps cpu = 1 / (CPU time per frame): the single-core rate; fps wall includes waiting for the CPU "
        "when other processes run. trace = ray-scene intersection, sample = mip-mapped texture lookup."
    )


if __name__ == "__main__":
    main()
