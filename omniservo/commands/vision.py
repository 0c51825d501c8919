"""``omniservo vision``: the vision pipeline offline.

    omniservo vision estimate --calib FILE --goal GOAL_IMAGE --current IMAGE [--json] [--show OUT.png]

One pair of images in; the relative pose (goal → current, ``x2 = R x1 + t``, body frames), the heading
change, y1, y2, both epipoles, the arc lengths, the inlier count and the quality flag out. ``--goal`` may
also be a goal folder (then ``--calib`` defaults to the calibration saved in it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("vision", help="the vision pipeline offline (estimate from a pair of images)",
                              description="Run the vision pipeline on images.")
    sub = p.add_subparsers(dest="vision_command", metavar="ACTION")
    e = sub.add_parser("estimate", help="relative pose, y1, y2, epipoles and arc lengths from two images")
    e.add_argument("--calib", default=None,
                   help="calibration file: the project's camera YAML, OpenCV omnidir (YAML/XML) or Kalibr "
                        "camchain; or a name in config/cameras/")
    e.add_argument("--goal", required=True, help="the goal image (or a goal folder)")
    e.add_argument("--current", required=True, help="the current image")
    e.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    e.add_argument("--show", metavar="OUT.png", default=None,
                   help="draw the matches and the epipolar conics over the goal image into OUT.png")
    e.add_argument("--method", choices=("planar", "general"), default="planar",
                   help="relative-pose model: planar motion (flat floor, default) or general 3-D motion")
    e.add_argument("--detector", choices=("orb", "akaze", "sift"), default="orb",
                   help="feature detector and descriptor (default orb)")
    e.add_argument("--kalibr-camera", default=None,
                   help="which camN of a Kalibr camchain (default: the first)")
    e.set_defaults(func=_estimate)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _read_image(path: str, what: str):
    from pathlib import Path

    import cv2

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what} image {p}: no such file")
    if not p.is_file():
        raise ValueError(f"{what} image {p}: not a file")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{what} image {p}: not a readable image")
    return img


def _estimate(args: argparse.Namespace) -> int:
    try:
        return _estimate_impl(args)
    except Exception as exc:  # one line, naming the file
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"omniservo vision estimate: error: {msg}", file=sys.stderr)
        return 1


def _estimate_impl(args: argparse.Namespace) -> int:
    import dataclasses
    import time
    from pathlib import Path

    from vision.camera import load_calibration
    from vision.features import FeatureConfig
    from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline

    goal_path = Path(args.goal)
    camera = None
    if goal_path.is_dir():
        from vision.features import to_gray
        from vision.goal import load_goal

        rec = load_goal(goal_path)
        goal_img = to_gray(rec.image)
        camera = rec.camera
    else:
        goal_img = None
    if args.calib is not None:
        calib = Path(args.calib)
        if not calib.is_file():
            from omniservo.paths import resolve_config

            try:
                calib = resolve_config(args.calib, "cameras")
            except FileNotFoundError as exc:
                raise FileNotFoundError(f"calibration {args.calib}: no such file") from exc
        camera = load_calibration(calib, camera=args.kalibr_camera)
    if camera is None:
        raise ValueError("--calib is required (unless --goal is a goal folder)")
    if goal_img is None:
        goal_img = _read_image(args.goal, "goal")
    cur_img = _read_image(args.current, "current")
    h, w = goal_img.shape[:2]
    if cur_img.shape[:2] != (h, w):
        raise ValueError(f"current image {args.current}: size {cur_img.shape[1]}x{cur_img.shape[0]} differs "
                         f"from the goal's {w}x{h}")
    if not camera.width or not camera.height:  # OpenCV/Kalibr files may omit the size
        camera = dataclasses.replace(camera, width=w, height=h)

    cfg = PipelineConfig(features=FeatureConfig(detector=args.detector), method=args.method)
    goal = GoalImage.from_image(goal_img, camera, cfg)
    pipe = VisionPipeline(camera, goal, cfg)
    m = pipe.process(cur_img, time.time_ns())

    if args.show:
        _draw(args.show, goal_img, camera, m)
    if args.json:
        d = m.to_dict()
        d.update({"goal": str(args.goal), "current": str(args.current), "goal_features": len(goal),
                  "matches": int(m.n_tracks), "method": args.method, "detector": args.detector})
        print(json.dumps(d))
        return 0

    def deg(x):
        return "n/a" if not math.isfinite(x) else f"{math.degrees(x):+.2f} deg"

    def vec(v):
        return "(" + ", ".join("n/a" if not math.isfinite(x) else f"{x:+.4f}" for x in v) + ")"

    print(f"goal            {args.goal}  ({w}x{h}, {len(goal)} features)")
    print(f"current         {args.current}  ({m.n_tracks} matched, {m.inliers} inliers)")
    print(f"quality         {m.quality}  (parallax {m.parallax_deg:.2f} deg, epipole std "
          f"{m.epipole_std_deg:.2f} deg)")
    print(f"y1, y2          {deg(m.y1)}, {deg(m.y2)}")
    print(f"heading change  {deg(m.heading_change_rad)}")
    print(f"e_goal          {vec(m.e_goal)}  (goal body frame, toward the current position)")
    print(f"e_current       {vec(m.e_current)}  (current body frame, toward the goal)")
    print(f"t               {vec(m.t)}  (x2 = R x1 + t, unit)")
    print("R               " + "  ".join(vec(r) for r in m.R))
    sm = "n/a" if not math.isfinite(m.s) else f"{m.s:+.4f} rad ({m.s_px:+.1f} px)"
    print(f"s_mean          {sm}  over {len(m.s_i)} features")
    print(f"latency         {m.latency_s * 1e3:.1f} ms")
    if args.show:
        print(f"picture         {args.show}")
    return 0


def _draw(out: str, goal_img, camera, m) -> None:
    """Matches (goal: cross; current, rotated into the goal's orientation: circle; joined) and the
    epipolar conics through the epipole over the goal image (the paper's Fig. 11)."""
    import cv2
    import numpy as np

    from vision import epipolar
    from vision.pipeline import lift_body

    img = cv2.cvtColor(goal_img, cv2.COLOR_GRAY2BGR) if goal_img.ndim == 2 else goal_img.copy()
    good = np.isfinite(m.e_goal).all()
    if good and len(m.goal_px):
        rays, ok = lift_body(camera, m.goal_px)
        step = max(1, len(rays) // 25)
        for r in rays[ok][::step]:
            try:
                px, valid = epipolar.epipolar_conic_px(camera, m.e_goal, r)
            except ValueError:
                continue
            # draw the valid runs of the conic as polylines
            idx = np.flatnonzero(valid)
            if idx.size < 2:
                continue
            runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
            for run in runs:
                if run.size >= 2:
                    cv2.polylines(img, [px[run].round().astype(np.int32).reshape(-1, 1, 2)], False,
                                  (200, 120, 0), 1, cv2.LINE_AA)
    # current features with the rotation removed (R^T x2, goal orientation): they lie on their conics
    cur = m.current_px
    if len(cur) and np.isfinite(m.R).all():
        rays_c, okc = lift_body(camera, cur)
        px, okp = camera.project_body(rays_c @ np.asarray(m.R))
        cur = np.where((okc & okp)[:, None], px, cur)
    for g, c in zip(m.goal_px, cur, strict=True):
        gi = (int(round(g[0])), int(round(g[1])))
        ci = (int(round(c[0])), int(round(c[1])))
        cv2.line(img, gi, ci, (0, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(img, ci, 3, (0, 255, 0), 1, cv2.LINE_AA)
        cv2.drawMarker(img, gi, (0, 0, 255), cv2.MARKER_CROSS, 6, 1)
    if good:
        for e, col in ((m.e_goal, (0, 0, 255)), (-np.asarray(m.e_goal), (255, 0, 255))):
            p, v = camera.project_body(np.asarray(e, float).reshape(1, 3))
            if v[0]:
                cv2.drawMarker(img, tuple(int(round(c)) for c in p[0]), col, cv2.MARKER_DIAMOND, 18, 2)
    label = f"{m.quality}  inliers {m.inliers}"
    if math.isfinite(m.y1):
        label += f"  y1 {math.degrees(m.y1):+.1f}  y2 {math.degrees(m.y2):+.1f} deg"
    cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, "x goal  o current (rotation removed)  - epipolar conics  <> epipole (red) and antipode",
                (8, img.shape[0] - 10),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(out), img):
        raise OSError(f"{out}: cannot write the picture")
