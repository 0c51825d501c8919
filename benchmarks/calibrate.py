"""Camera calibration on ONE core: time, accuracy, the distortion models, agreement with OpenCV.

Usage: ``python benchmarks/calibrate.py [--images 10] [--seed 0] [--sets 5] [--detector 40] [--small 19]
[--keep DIR]``

1. Renders ``--images`` views of an 8 x 6 checkerboard (0.04 m squares) with the fake omnicamera at
   1024 x 768 (a paraboloid, gamma 240 px, annulus 48..380 px, no lens distortion, sensor noise 1 grey
   level, blur 0.5 px) and times ``omniservo camera calibrate`` (its defaults: ``--distortion auto``) on
   them in this process (CPU and wall, by stage). Target: <= 5 s including detection.
2. The whole-image detector: exhaustive search first and the accuracy flag only when that fails (what
   ``detect_board`` does) against both flags on every picture: boards found, corner errors against the
   renderer's corners, CPU, on ``--detector`` views at 640 x 480 and as many at 1024 x 768.
3. Fits the same corners with ``cv2.omnidir.calibrate`` by hand (flags 0, the same criteria): the RMS of
   the command's ``--no-reject --distortion full`` fit must agree within 1 %; also on OpenCV's real
   corners (``tests/data/omnidir/omni_calib_data.xml``), where ``--distortion auto`` is shown model by
   model.
4. Accuracy against the renderer's camera with xi free: auto, none, full, and ``--parabolic``; then auto
   over ``--sets`` render sets (640 x 480; 6, 8 and 12 views each) against the full model.
5. Why the distortion terms decide xi: for xi near 1, (xi + d, gamma (1 + d / 2), k1 = d / 2) images the
   sphere like (1, gamma, 0) to a few 1e-4 px; and synthetic corners (this project's camera model, 0.05
   px noise) reaching from the blind spot to the rim do not pin xi with k1 free.
6. The perspective-view search: ``--small`` small, far boards at 640 x 480 (squares of 3-5 px), how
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


def camera_of(j: dict) -> UnifiedCamera:
    c = j["camera"]
    return UnifiedCamera(xi=c["xi"], fx=c["fx"], fy=c["fy"], skew=c["skew"], cx=c["cx"], cy=c["cy"],
                         k1=c["distortion"][0], k2=c["distortion"][1], p1=c["distortion"][2],
                         p2=c["distortion"][3])


def horizon(cam: UnifiedCamera) -> float:
    free = replace(cam, r_min=0.0, r_max=math.inf, width=0, height=0)
    a = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    px, _ = free.project(np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)]))
    return float(np.mean(np.hypot(px[:, 0] - cam.cx, px[:, 1] - cam.cy)))


def best_order(corners: np.ndarray, truth: np.ndarray, cols: int = 8, rows: int = 6) -> np.ndarray:
    g = corners.reshape(rows, cols, 2)
    return min((x.reshape(-1, 2) for x in (g, g[::-1], g[:, ::-1], g[::-1, ::-1])),
               key=lambda x: float(np.sum((x - truth) ** 2)))


def detector_check(scene: Scene, n: int, seed: int) -> None:
    """Section 2: exhaustive first (the detector) against exhaustive + accuracy always."""
    cam640 = load_calibration(ROOT / "config" / "cameras" / "sim_paraboloid_640.yaml")
    sets = []
    for cfg, ring in ((str(ROOT / "config" / "cameras" / "sim_paraboloid_640.yaml"),
                       (cam640.cx, cam640.cy, 30.0, 238.0)), (CAM1024, (511.5, 383.5, 48.0, 380.0))):
        r = OmniRenderer(cfg, scene, noise_std=1.0, blur_sigma=0.5)
        for _, img, uv in render_calibration_views(r, n, seed=seed + 5, distance=(0.25, 0.7)):
            sets.append((img, uv, ring))
    board = cb.BoardSpec(8, 6, 0.04)
    pair_only = lambda g, c, r: (lambda f: f[1].reshape(-1, 2).astype(np.float64) if f[0] else None)(  # noqa: E731
        cv2.findChessboardCornersSB(g, (c, r), flags=cb._detector_flags()))
    rows = []
    original = cb._find_whole
    try:
        for name, fn in (("exhaustive, then + accuracy when that fails (the detector)", original),
                         ("exhaustive + accuracy on every picture (before)", pair_only)):
            cb._find_whole = fn
            c0 = time.process_time()
            errs, found = [], 0
            for img, uv, ring in sets:
                d = cb.detect_board(img, board, ring=ring)
                if d.found:
                    found += 1
                    errs.append(np.linalg.norm(best_order(d.corners, uv) - uv, axis=1)[d.keep])
            cpu = (time.process_time() - c0) / len(sets)
            e = np.concatenate(errs)
            rows.append([name, f"{found} of {len(sets)}", f"{np.median(e):.3f}",
                         f"{np.percentile(e, 99):.3f}", f"{cpu:.3f}"])
    finally:
        cb._find_whole = original
    print(f"## Whole-image detector: {len(sets)} rendered views ({n} at 640x480, {n} at 1024x768, "
          "0.25-0.7 m)\n")
    table(rows, ["flags", "boards found", "corner error median px", "p99 px", "cpu s per picture"])


def synthetic_views(cam: UnifiedCamera, n: int, rng: np.random.Generator, noise: float = 0.05):
    """``n`` views of an 8 x 6 board (0.04 m) around ``cam`` (this project's model), 0.3-0.55 m away,
    from below the camera to above its horizon; Gaussian noise."""
    board = cb.BoardSpec(8, 6, 0.04)
    obj = board.object_points()
    views = []
    while len(views) < n:
        az, z = rng.uniform(0, 2 * math.pi), rng.uniform(-0.35, 0.75)
        d = np.array([math.sqrt(1 - z * z) * math.cos(az), math.sqrt(1 - z * z) * math.sin(az), z])
        normal = -d + rng.normal(0, 0.35, 3)
        normal /= np.linalg.norm(normal)
        a = np.cross(normal, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        R = np.column_stack([a, np.cross(normal, a), normal])
        X = obj @ R.T + (rng.uniform(0.3, 0.55) * d - R @ obj.mean(axis=0))
        px, ok = cam.project(X)
        if ok.all():
            views.append(cb.View(f"v{len(views)}", px + rng.normal(0, noise, px.shape), obj.copy(),
                                 np.arange(board.n), "synthetic"))
    return views


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sets", type=int, default=5, help="render sets for xi over sets (0: skip)")
    ap.add_argument("--detector", type=int, default=40, help="views per resolution for the detector check "
                                                             "(0: skip)")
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
          f"{j['corners']['used']}; fits after the first: {j['fits_after_first']}; distortion "
          f"{j['distortion']['model']}\n")

    # 2. the detector
    if args.detector:
        print("the whole-image detector ...", file=sys.stderr)
        detector_check(scene, args.detector, args.seed)

    # 3. agreement with OpenCV by hand, and the models on the real corners
    cs = cb.read_corner_file(work / "cam.corners.yaml")
    rows = []
    plain = cb.calibrate(cs.views, cs.image_size, reject=False, distortion="full")
    ref = by_hand(cs.views, cs.image_size)
    rows.append(["rendered, 1024x768 (the corners above)", f"{plain.rms:.5f}", f"{ref:.5f}",
                 f"{100 * abs(plain.rms / ref - 1):.4f}"])
    real = cb.read_corner_file(ROOT / "tests" / "data" / "omnidir" / "omni_calib_data.xml")
    plain_r = cb.calibrate(real.views, real.image_size, reject=False, distortion="full")
    ref_r = by_hand(real.views, real.image_size)
    rows.append(["OpenCV's real omnidir corners, 1280x960", f"{plain_r.rms:.5f}", f"{ref_r:.5f}",
                 f"{100 * abs(plain_r.rms / ref_r - 1):.4f}"])
    print("## Agreement with cv2.omnidir.calibrate by hand (same corners, flags 0, criteria 200 / 1e-8)\n")
    table(rows, ["corners", "omniservo RMS px (--no-reject --distortion full)", "by hand RMS px",
                 "difference %"])
    c0 = time.process_time()
    robust_r = cb.calibrate(real.views, real.image_size)
    t_real = time.process_time() - c0
    print(f"OpenCV's real corners with the defaults (outlier rounds, --distortion auto; {t_real:.2f} s cpu): "
          f"{robust_r.corners_given - robust_r.corners_used} of {robust_r.corners_given} corners dropped in "
          f"{robust_r.rounds} rounds, RMS {robust_r.first_rms:.3f} -> {robust_r.rms:.3f} px; the models on "
          "the corners kept:\n")
    table([[m.model, ", ".join(m.free) or "-", f"{m.rms:.4f}",
            "" if m.model == "full" else f"{100 * m.gain:.2f} %", "" if m.model == "full" else f"{m.lr:.1f}",
            "" if m.model == "full" else cb.p_text(m.p)[2:], f"{m.camera.xi:.4f} ± {m.std['xi']:.4f}",
            f"{horizon(m.camera):.1f}", "yes" if m.chosen else ""] for m in robust_r.models],
          ["model", "free", "RMS px", "full lowers the RMS by", "likelihood ratio", "p", "xi ± std error",
           "horizon radius px", "chosen"])

    # 4. accuracy
    runs = [("--distortion auto (the default)", j)]
    for name, extra in (("--distortion none", ["--distortion", "none"]),
                        ("--distortion full (OpenCV's model)", ["--distortion", "full"]),
                        ("--parabolic (xi = 1), auto", ["--parabolic"])):
        jj, _, _, _ = run_command(["camera", "calibrate", "--corners", str(work / "cam.corners.yaml"), *extra,
                                   "--json"])
        runs.append((name, jj))
    rows = []
    for name, jj in runs:
        c = jj["camera"]
        cam = camera_of(jj)
        xi_std = jj["std_errors"]["xi"] or 0.0
        rows.append([name, jj["distortion"]["model"], f"{jj['rms_px']:.3f}",
                     f"{math.hypot(c['cx'] - 511.5, c['cy'] - 383.5):.3f}",
                     "1 (fixed)" if jj["xi_fixed"] else f"{c['xi']:.4f} ± {xi_std:.4f}",
                     f"{100 * (c['fx'] / 240 - 1):+.3f}", f"{100 * (c['fy'] / 240 - 1):+.3f}",
                     f"{ray_error(truth, cam):.3f}"])
    cov = " / ".join(f"{100 * x:.0f}" for x in j["checks"]["coverage_rings"])
    print("## Accuracy against the renderer's camera (xi 1, gamma 240 px, centre (511.5, 383.5), no lens "
          f"distortion; corners in {cov} % of the cells, rings inner -> outer)\n")
    table(rows, ["fit", "distortion", "RMS px", "centre error px", "xi ± std error", "fx error %",
                 "fy error %", "worst ray px"])
    if args.sets:
        print(f"auto on {args.sets} render sets at 640x480 ...", file=sys.stderr)
        r6 = OmniRenderer(str(ROOT / "config" / "cameras" / "sim_paraboloid_640.yaml"), scene, noise_std=1.0,
                          blur_sigma=0.5)
        rows = []
        for n in (6, 8, 12):
            got = {"auto": [], "full": []}
            for s in range(args.sets):
                imgs = [img for _, img, _ in render_calibration_views(r6, n, seed=s)]
                a = find_annulus(np.max(np.stack(imgs), axis=0))
                ring = (a.cx, a.cy, a.r_inner, a.r_outer)
                views = [d.view(board) for d in (cb.detect_board(im, board, ring=ring, name=f"v{i}")
                                                 for i, im in enumerate(imgs)) if d.found]
                for key in got:
                    cal = cb.calibrate(views, (640, 480), distortion=key)
                    c = cal.camera
                    got[key].append((abs(c.xi - 1), max(abs(c.fx / 150 - 1), abs(c.fy / 150 - 1)),
                                     math.hypot(c.cx - 319.5, c.cy - 239.5), cal.rms, cal.distortion,
                                     cal.models[0].p if cal.models else math.nan))
            for key, v in got.items():
                e = np.array([x[:4] for x in v])
                models = sorted({x[4] for x in v})
                ps = [x[5] for x in v if math.isfinite(x[5])]
                rows.append([f"{n}", key, ", ".join(models), f"{e[:, 0].max():.4f}",
                             f"{100 * e[:, 1].max():.3f}", f"{e[:, 2].max():.3f}", f"{e[:, 3].max():.3f}",
                             f"{min(ps):.2f}" if ps else ""])
        print(f"## xi free over {args.sets} render sets (640x480, gamma 150 px; the issue's bounds: xi 0.01, "
              "gamma 0.5 %, centre 0.5 px, RMS 0.2 px), the worst set of each\n")
        table(rows, ["views", "--distortion", "model", "|xi - 1| max", "gamma error max %",
                     "centre error max px", "RMS max px", "p of none (min)"])

    # 5. why: the degeneracy, and coverage does not cure it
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
    print("With k1 and k2 free, the best gamma, k1, k2 for xi = 1 + d image the annulus like xi = 1 (radius "
          "48..380 px):\n")
    table(rows, ["d (xi - 1)", "gamma change %", "k1", "k2", "largest difference px"])
    cam = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=639.5, cy=479.5, width=1280, height=960, r_min=60,
                        r_max=476)
    rng = np.random.default_rng(args.seed)
    rows = []
    for n in (10, 40):
        for _ in range(3):
            views = synthetic_views(cam, n, rng)
            pts = np.vstack([v.image_points for v in views])
            rad = np.hypot(pts[:, 0] - 639.5, pts[:, 1] - 479.5)
            full = cb.calibrate(views, (1280, 960), reject=False, distortion="full")
            none = cb.calibrate(views, (1280, 960), reject=False, distortion="none")
            rows.append([f"{n}", f"{rad.min():.0f}..{rad.max():.0f}",
                         f"{full.camera.xi:.4f} ± {full.std['xi']:.3f}",
                         f"{none.camera.xi:.5f} ± {none.std['xi']:.5f}"])
    print("Synthetic corners (this project's model: xi 1, gamma 300 px, annulus 60..476 px, 0.05 px noise): "
          "more of the annulus does not pin xi while k1 is free; held at 0 it is:\n")
    table(rows, ["views", "corner radii px", "xi, distortion full", "xi, distortion none"])

    # 6. the perspective-view search on small boards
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
            d = cb.detect_board(img, board, ring=ring, guess=guess, whole_image=False)  # the second pass
            t_view += time.process_time() - c0
            n += 1
            if d.found:
                found_view += 1
                best = best_order(d.corners, uv)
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
