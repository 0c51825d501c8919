"""Camera calibration on ONE core: time, accuracy, and agreement with cv2.omnidir.calibrate.

Usage: ``python benchmarks/calibrate.py [--images 10] [--seed 0] [--small 19] [--keep DIR]``

1. Renders ``--images`` views of an 8 x 6 checkerboard (0.04 m squares) with the fake omnicamera at
   1024 x 768 (a paraboloid, gamma 240 px, annulus 48..380 px, sensor noise 1 grey level, blur 0.5 px)
   and times ``omniservo camera calibrate`` on them in this process (CPU and wall, by stage: reading,
   annulus, detection, fit with the outlier rounds, checks). Target: <= 5 s including detection.
2. Fits the same corners with ``cv2.omnidir.calibrate`` by hand (same flags and criteria): the RMS must
   agree within 1 %; also on OpenCV's real corners (``tests/data/omnidir/omni_calib_data.xml``).
3. Accuracy against the renderer's camera: principal point, horizon radius, and where every ray of the
   annulus lands, with xi free and fixed (``--parabolic``); and why xi is free in name only: for xi
   near 1, (xi + d, gamma (1 + d / 2), k1 = d / 2) images the sphere like (1, gamma, 0) to a few 1e-4 px.
4. The perspective-view search: ``--small`` small, far boards at 640 x 480 (squares of 3-5 px), how
   many the whole-image detector finds and how many the search on magnified perspective views adds.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from omniservo.cli import main as omniservo_main  # noqa: E402
from sim_hw.omnicam import OmniRenderer, render_calibration_views  # noqa: E402
from sim_hw.scene import Board, Scene  # noqa: E402
from vision import calibrate as cb  # noqa: E402
from vision.annulus import find_annulus  # noqa: E402
from vision.camera import UnifiedCamera, load_calibration  # noqa: E402

CAM1024 = {"model": "unified", "xi": 1.0, "fx": 240.0, "fy": 240.0, "skew": 0.0, "cx": 511.5, "cy": 383.5,
           "distortion": [0.0, 0.0, 0.0, 0.0], "width": 1024, "height": 768,
           "valid_annulus": {"r_min": 48.0, "r_max": 380.0}, "mounting": {"yaw": 0.0, "height": 0.5},
           "mirror": {"type": "paraboloid", "a": 0.0334}}
ROOM = {"x": [-3.0, 3.0], "y": [-3.0, 3.0], "height": 2.8}
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)


def table(rows: list[list[str]], head: list[str]) -> None:
    w = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    print("| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |")
    print("|" + "|".join("-" * (x + 2) for x in w) + "|")
    for r in rows:
        print("| " + " | ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) + " |")
    print()


def run_command(argv: list[str]) -> tuple[dict, float, float, str]:
    out, err = io.StringIO(), io.StringIO()
    t0, c0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = omniservo_main(argv)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if code != 0:
        raise SystemExit(f"omniservo {' '.join(argv)} failed: {err.getvalue().strip()}")
    return json.loads(out.getvalue()), wall, cpu, err.getvalue()


def by_hand(views: list[cb.View], size: tuple[int, int], flags: int = 0) -> float:
    obj = [np.ascontiguousarray(v.object_points.reshape(-1, 1, 3)) for v in views]
    img = [np.ascontiguousarray(v.image_points.reshape(-1, 1, 2)) for v in views]
    return float(cv2.omnidir.calibrate(obj, img, size, None, None, None, flags, CRIT)[0])


def ray_error(truth: UnifiedCamera, cam: UnifiedCamera) -> float:
    """Largest distance (px) between where the two cameras put the rays of ``truth``'s annulus."""
    t = replace(truth, r_min=0.0, r_max=math.inf)
    c = replace(cam, r_min=0.0, r_max=math.inf, width=0, height=0)
    a = np.linspace(0, 2 * math.pi, 90, endpoint=False)
    worst = 0.0
    for r in np.linspace(truth.r_min, truth.r_max, 16):
        px = np.column_stack([truth.cx + r * np.cos(a), truth.cy + r * np.sin(a)])
        rays, _ = t.lift(px)
        back, _ = c.project(rays)
        worst = max(worst, float(np.max(np.linalg.norm(back - px, axis=1))))
    return worst


def stages(folder: Path, board: cb.BoardSpec) -> dict[str, float]:
    """CPU seconds of each stage, as the command runs them."""
    out: dict[str, float] = {}
    c = time.process_time()
    imgs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted(folder.glob("*.png"))]
    out["read"] = time.process_time() - c
    c = time.process_time()
    a = find_annulus(np.max(np.stack(imgs), axis=0))
    out["annulus"] = time.process_time() - c
    ring = (a.cx, a.cy, a.r_inner, a.r_outer)
    c = time.process_time()
    dets = [cb.detect_board(im, board, ring=ring) for im in imgs]
    out["detection"] = time.process_time() - c
    views = [d.view(board) for d in dets if d.found]
    c = time.process_time()
    cal = cb.calibrate(views, (imgs[0].shape[1], imgs[0].shape[0]))
    out["fit"] = time.process_time() - c
    c = time.process_time()
    cb.check_calibration(cal)
    out["checks"] = time.process_time() - c
    out["found"] = sum(d.found for d in dets)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--small", type=int, default=19, help="small far boards for the perspective-view search "
                                                          "(0: skip that part)")
    ap.add_argument("--keep", default=None, help="keep the rendered pictures and outputs in this folder")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="calib_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    pics = work / "pictures"
    pics.mkdir(exist_ok=True)
    scene = Scene.from_config({"seed": 3, "texel": 0.01, "room": ROOM})
    print(f"rendering {args.images} views at 1024x768 ...", file=sys.stderr)
    r = OmniRenderer(CAM1024, scene, noise_std=1.0, blur_sigma=0.5)
    for i, (_, img, _) in enumerate(render_calibration_views(r, args.images, seed=args.seed)):
        cv2.imwrite(str(pics / f"board_{i:02d}.png"), img)
    truth = UnifiedCamera(xi=1.0, fx=240.0, fy=240.0, cx=511.5, cy=383.5, width=1024, height=768, r_min=48.0,
                          r_max=380.0)
    board = cb.BoardSpec(8, 6, 0.04)

    # 1. time
    print("timing omniservo camera calibrate ...", file=sys.stderr)
    j, wall, cpu, _ = run_command(["camera", "calibrate", str(pics), "--board", "8x6", "--square", "0.04",
                                   "--out", str(work / "cam.yaml"), "--json"])
    st = stages(pics, board)
    print(f"## Time: {args.images} pictures at 1024x768, one core (cv2.setNumThreads(1))\n")
    table([["omniservo camera calibrate (end to end)", f"{cpu:.2f}", f"{wall:.2f}", "5.0",
            "yes" if cpu <= 5.0 else "no"]] +
          [[f"  {k}", f"{v:.2f}", "", "", ""] for k, v in st.items() if k != "found"],
          ["stage", "cpu s", "wall s", "target s", "met"])
    print(f"boards found: {j['images']['found']} of {j['images']['given']}; corners used "
          f"{j['corners']['used']}; fits after the first: {j['fits_after_first']}\n")

    # 2. agreement with OpenCV by hand
    cs = cb.read_corner_file(work / "cam.corners.yaml")
    rows = []
    plain = cb.calibrate(cs.views, cs.image_size, reject=False)
    ref = by_hand(cs.views, cs.image_size)
    rows.append(["rendered, 1024x768 (the corners above)", f"{plain.rms:.5f}", f"{ref:.5f}",
                 f"{100 * abs(plain.rms / ref - 1):.4f}"])
    real = cb.read_corner_file(ROOT / "tests" / "data" / "omnidir" / "omni_calib_data.xml")
    plain_r = cb.calibrate(real.views, real.image_size, reject=False)
    ref_r = by_hand(real.views, real.image_size)
    rows.append(["OpenCV's real omnidir corners, 1280x960", f"{plain_r.rms:.5f}", f"{ref_r:.5f}",
                 f"{100 * abs(plain_r.rms / ref_r - 1):.4f}"])
    robust_r = cb.calibrate(real.views, real.image_size)
    print("## Agreement with cv2.omnidir.calibrate by hand (same corners, flags 0, criteria 200 / 1e-8)\n")
    table(rows, ["corners", "omniservo RMS px", "by hand RMS px", "difference %"])
    def horizon(cam: UnifiedCamera) -> float:
        free = replace(cam, r_min=0.0, r_max=math.inf, width=0, height=0)
        a = np.linspace(0, 2 * math.pi, 360, endpoint=False)
        px, _ = free.project(np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)]))
        return float(np.mean(np.hypot(px[:, 0] - cam.cx, px[:, 1] - cam.cy)))

    p_, q_ = plain_r.camera, robust_r.camera
    print(f"with the outlier rounds, the real corners: RMS {robust_r.first_rms:.3f} -> {robust_r.rms:.3f} "
          f"px, {robust_r.corners_given - robust_r.corners_used} of {robust_r.corners_given} corners dropped "
          f"in {robust_r.rounds} rounds; xi {p_.xi:.3f} -> {q_.xi:.3f}, fx {p_.fx:.1f} -> {q_.fx:.1f}, but "
          f"the horizon radius {horizon(p_):.1f} -> {horizon(q_):.1f} px\n")

    # 3. accuracy
    jp, _, _, _ = run_command(["camera", "calibrate", "--corners", str(work / "cam.corners.yaml"),
                               "--parabolic", "--json"])
    rows = []
    for name, jj in (("xi free", j), ("--parabolic (xi = 1)", jp)):
        c = jj["camera"]
        cam = UnifiedCamera(xi=c["xi"], fx=c["fx"], fy=c["fy"], skew=c["skew"], cx=c["cx"], cy=c["cy"],
                            k1=c["distortion"][0], k2=c["distortion"][1], p1=c["distortion"][2],
                            p2=c["distortion"][3])
        rows.append([name, f"{jj['rms_px']:.3f}", f"{math.hypot(c['cx'] - 511.5, c['cy'] - 383.5):.3f}",
                     f"{c['xi']:.4f} ± {jj['std_errors']['xi'] or 0:.3f}",
                     f"{100 * (c['fx'] / 240 - 1):+.3f}", f"{100 * (c['horizon_radius_px'] / 240 - 1):+.3f}",
                     f"{ray_error(truth, cam):.3f}",
                     " / ".join(f"{100 * x:.0f}" for x in jj["checks"]["coverage_rings"])])
    print("## Accuracy against the renderer's camera (xi 1, gamma 240 px, centre (511.5, 383.5))\n")
    table(rows, ["fit", "RMS px", "centre error px", "xi ± std", "fx error %", "horizon radius error %",
                 "worst ray px", "coverage % (rings in -> out)"])
    rows = []
    g = 240.0
    th = np.linspace(2 * math.atan(48 / g), 2 * math.atan(380 / g), 400)
    r_true = g * np.sin(th) / (np.cos(th) + 1)
    for d in (0.01, 0.05, 0.1, 0.3):
        m = np.sin(th) / (np.cos(th) + 1 + d)
        A = np.column_stack([m, m**3, m**5])
        sol, *_ = np.linalg.lstsq(A, r_true, rcond=None)
        rows.append([f"{d:+.2f}", f"{100 * (sol[0] / g - 1):+.2f}", f"{sol[1] / sol[0]:+.4f}",
                     f"{sol[2] / sol[0]:+.5f}", f"{float(np.abs(A @ sol - r_true).max()):.1e}"])
    print("xi is not determined by corners when k1 and k2 are free: the best gamma, k1, k2 for xi = 1 + d "
          "image the annulus like xi = 1 (radius 48..380 px):\n")
    table(rows, ["d (xi - 1)", "gamma change %", "k1", "k2", "largest difference px"])

    # 4. the perspective-view search on small boards
    if args.small:
        print(f"rendering {args.small} small far boards at 640x480 ...", file=sys.stderr)
        r6 = OmniRenderer(str(ROOT / "config" / "cameras" / "sim_paraboloid_640.yaml"), scene, noise_std=1.0,
                          blur_sigma=0.5)
        rng = np.random.default_rng(args.seed + 2)
        n = found_full = found_view = 0
        errs, t_view = [], 0.0
        while n < args.small:
            az, dist, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.6, 1.2), rng.uniform(-0.9, 0.35)
            c = (dist * math.cos(az) * math.cos(el), dist * math.sin(az) * math.cos(el),
                 0.5 + dist * math.sin(el))
            toward = np.array((0, 0, 0.5)) + rng.normal(0, 0.15, 3)
            b = Board.facing(8, 6, 0.03, c, toward, rng.uniform(-0.6, 0.6))
            try:
                rr = r6.for_scene(scene.with_boards([b]))
            except ValueError:
                continue
            uv, vis = rr.board_corners((0, 0, 0), b)
            if not vis.all():
                continue
            img = rr.render((0, 0, 0))
            ring = (319.5, 239.5, 30.0, 238.0)
            d = cb.detect_board(img, board, ring=ring)
            if d.found:
                n += 1
                found_full += 1
                continue
            guess = UnifiedCamera(xi=1.0, fx=0.7 * 238, fy=0.7 * 238, cx=319.5, cy=239.5)
            c0 = time.process_time()
            d = cb.detect_board(img, board, ring=ring, guess=guess)
            t_view += time.process_time() - c0
            n += 1
            if d.found:
                found_view += 1
                g_ = d.corners.reshape(6, 8, 2)
                best = min((x.reshape(-1, 2) for x in (g_, g_[::-1], g_[:, ::-1], g_[::-1, ::-1])),
                           key=lambda x: float(np.sum((x - uv) ** 2)))
                errs.append(float(np.sqrt(np.mean(np.sum((best - uv) ** 2, axis=1)))))
        missed = n - found_full
        print(f"## Perspective-view search: {n} small far boards at 640x480 (0.03 m squares, 0.6-1.2 m)\n")
        table([["whole image", str(found_full), "", ""],
               ["perspective views (rough camera: xi 1, gamma 0.7 rim)", f"{found_view} of {missed}",
                f"{np.median(errs):.3f}" if errs else "-", f"{t_view / max(missed, 1):.2f}"]],
              ["detector", "boards found", "median corner error px", "cpu s per picture"])
    print(f"(pictures and outputs in {work})", file=sys.stderr)
    _ = load_calibration(work / "cam.yaml")
    return 0


if __name__ == "__main__":
    sys.exit(main())
