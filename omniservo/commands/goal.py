"""``omniservo goal``: capture the goal image (with its calibration and mounting) and show its features.

    omniservo goal capture --camera CONFIG --out goal/ [--source 0|/dev/video0|FILE|FOLDER|sim:SCENARIO]
    omniservo goal show goal/ [--out features.png]
"""

from __future__ import annotations

import argparse
import math
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("goal", help="capture or show the goal image",
                              description="The goal image, saved with the calibration it was taken with.")
    sub = p.add_subparsers(dest="goal_command", metavar="ACTION")

    c = sub.add_parser("capture", help="save a goal folder from a camera, a file or the simulator")
    c.add_argument("--camera", required=True,
                   help="camera calibration: a name in config/cameras/ or a file (project YAML, OpenCV "
                        "omnidir, Kalibr)")
    c.add_argument("--out", required=True, help="the goal folder to write")
    c.add_argument("--source", default="0",
                   help="where the image comes from: a device index or /dev/videoN, an image or video "
                        "file, a folder of images (the last one), the frames of a run log "
                        "LOG.mcap[#topic] (the last one), or sim:SCENARIO (the fake camera at the goal "
                        "pose); default: 0")
    c.add_argument("--skip", type=int, default=5,
                   help="frames to discard first from a live camera (auto exposure settles); default 5")
    c.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a frame; default 5")
    c.add_argument("--force", action="store_true", help="overwrite an existing goal folder")
    c.set_defaults(func=_capture)

    s = sub.add_parser("show", help="draw the goal's features (what the servo will match against)")
    s.add_argument("folder", help="a goal folder written by 'omniservo goal capture'")
    s.add_argument("--out", default=None, help="picture to write (PNG); default: FOLDER/features.png")
    s.add_argument("--detector", default=None, choices=("orb", "akaze", "sift"),
                   help="feature detector (default: the pipeline's)")
    s.set_defaults(func=_show)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _fail(what: str, exc: BaseException | str) -> int:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    print(f"omniservo goal {what}: error: {msg}", file=sys.stderr)
    return 1


def _capture(args: argparse.Namespace) -> int:
    try:
        return _capture_impl(args)
    except Exception as exc:  # every failure is one line naming the file / device
        return _fail("capture", exc)


def _capture_impl(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from omniservo.paths import resolve_config
    from vision.camera import load_calibration
    from vision.goal import GOAL_FILE, GoalError, save_goal

    if (Path(args.out) / GOAL_FILE).exists() and not args.force:
        raise GoalError(f"{args.out}: a goal is already saved there (use --force to overwrite)")
    cam_path = resolve_config(args.camera, "cameras")
    camera = load_calibration(cam_path)
    src = str(args.source)
    pose = None
    if src.startswith("sim:"):
        from sim_hw.omnicam import OmniRenderer
        from sim_hw.scenario import GOAL_POSE, load_scenario

        scenario = load_scenario(src[4:])
        renderer = OmniRenderer(str(cam_path), scenario.scene())
        pose = tuple(float(v) for v in getattr(scenario, "goal", GOAL_POSE))
        image = renderer.render(pose)
        stamp = time.time_ns()
    else:
        from omniservo.logsource import LogFrameSource  # registers LOG.mcap[#topic] as a source
        from vision.sources import DeviceSource, ImageFolderSource, open_source

        source = open_source(src, timeout_s=args.timeout)
        try:
            frame = None
            if isinstance(source, ImageFolderSource | LogFrameSource):
                for f in source:  # the last image of the folder, the last frame of the log
                    frame = f
            else:
                n = args.skip if isinstance(source, DeviceSource) else 0
                for _ in range(n + 1):
                    frame = source.read()
                    if frame is None:
                        break
            if frame is None:
                raise RuntimeError(f"{src}: delivered no frame")
            image, stamp = frame.image, frame.stamp_ns
        finally:
            source.close()
    if camera.width and camera.height and image.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"{src}: frame is {image.shape[1]}x{image.shape[0]} but {cam_path} is "
                         f"{camera.width}x{camera.height}")
    folder = save_goal(args.out, image, camera, stamp_ns=stamp, source=src, pose=pose, overwrite=args.force)
    where = "" if pose is None else (f" at pose ({pose[0]:.3f} m, {pose[1]:.3f} m, "
                                     f"{math.degrees(pose[2]):.1f} deg)")
    print(f"goal saved to {folder}: {image.shape[1]}x{image.shape[0]} from {src}{where}, calibration "
          f"{cam_path.name}")
    return 0


def _show(args: argparse.Namespace) -> int:
    try:
        return _show_impl(args)
    except Exception as exc:
        return _fail("show", exc)


def _show_impl(args: argparse.Namespace) -> int:
    from pathlib import Path

    import cv2
    import numpy as np

    from vision.features import FeatureConfig
    from vision.goal import load_goal
    from vision.pipeline import GoalImage, PipelineConfig

    rec = load_goal(args.folder)
    cfg = PipelineConfig(features=FeatureConfig(detector=args.detector or "orb"))
    goal = GoalImage.from_image(rec.image, rec.camera, cfg)
    img = rec.image if rec.image.ndim == 3 else cv2.cvtColor(rec.image, cv2.COLOR_GRAY2BGR)
    img = img.copy()
    cam = rec.camera
    c = (int(round(cam.cx)), int(round(cam.cy)))
    cv2.circle(img, c, int(round(cam.r_min)), (0, 200, 255), 1, cv2.LINE_AA)
    if math.isfinite(cam.r_max):
        cv2.circle(img, c, int(round(cam.r_max)), (0, 200, 255), 1, cv2.LINE_AA)
    # the horizon: the rays with zero elevation
    az = np.linspace(0, 2 * np.pi, 361)
    hor, ok = cam.project_body(np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1))
    pts = hor[ok].round().astype(np.int32)
    if len(pts) > 2:
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (255, 160, 0), 1, cv2.LINE_AA)
    for p, size in zip(goal.features.pts, goal.features.sizes, strict=True):
        cv2.circle(img, (int(round(p[0])), int(round(p[1]))), max(2, int(size / 4)), (0, 255, 0), 1,
                   cv2.LINE_AA)
    out = Path(args.out) if args.out else Path(args.folder) / "features.png"
    if not cv2.imwrite(str(out), img):
        raise OSError(f"{out}: cannot write the picture")
    pose = "" if rec.pose is None else (f", pose ({rec.pose[0]:.3f}, {rec.pose[1]:.3f}, "
                                        f"{math.degrees(rec.pose[2]):.1f} deg)")
    print(f"goal {rec.folder}: {img.shape[1]}x{img.shape[0]}, {len(goal)} {goal.features.detector} features "
          f"in the valid annulus (r {cam.r_min:.0f}-{cam.r_max:.0f} px), source {rec.source or '?'}{pose}")
    print(f"picture: {out}")
    return 0
