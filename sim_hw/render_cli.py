"""``omniservo sim camera``: render one frame of the fake omnicamera to an image file.

``register_camera(sim_subparsers)`` adds the ``camera`` sub-command to the ``sim`` command's
sub-parsers; the work is done by :func:`run_camera`, which can be called directly.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


def register_camera(sim_subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``camera --pose X Y THETA --out FILE.png [--scenario S] [--camera C] ...``."""
    p = sim_subparsers.add_parser(
        "camera",
        help="render one fake omnicamera frame from a pose",
        description="Render the image the simulated omnicamera sees from a pose (x, y in m, theta in rad, "
        "world frame = goal frame; theta may be given as an expression such as pi/2) in a scenario's room.",
    )
    p.add_argument(
        "--pose",
        nargs=3,
        metavar=("X", "Y", "THETA"),
        required=True,
        help="robot pose: x (m), y (m), theta (rad; 'pi/2' and the like accepted, a negative expression "
        "in parentheses: '(-pi/2)')",
    )
    p.add_argument("--out", required=True, help="output image file (PNG; the extension picks the format)")
    p.add_argument(
        "--scenario",
        default="paper_section6",
        help="scenario name in config/scenarios/ or a path (default: paper_section6)",
    )
    p.add_argument(
        "--camera",
        default=None,
        help="camera configuration name in config/cameras/ or a path (default: the scenario's)",
    )
    p.add_argument("--noise", type=float, default=0.0, help="pixel noise std (grey levels)")
    p.add_argument("--blur", type=float, default=0.0, help="Gaussian blur sigma (px)")
    p.add_argument("--exposure", type=float, default=1.0, help="exposure gain")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise")
    p.add_argument(
        "--landmarks",
        action="store_true",
        help="also draw the scene's landmark points where they project (visible ones)",
    )
    p.set_defaults(func=run_camera)
    return p


def run_camera(args: argparse.Namespace) -> int:
    import cv2

    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import _eval_number, load_scenario, resolve

    try:
        pose = tuple(_eval_number(v, "--pose", f"--pose[{i}]") for i, v in enumerate(args.pose))
        scenario = load_scenario(args.scenario)
        camera = resolve(args.camera, "cameras") if args.camera else scenario.camera_path()
        t0 = time.perf_counter()
        scene = scenario.scene()
        renderer = OmniRenderer(
            camera, scene, noise_std=args.noise, blur_sigma=args.blur, exposure=args.exposure, seed=args.seed
        )
        t1 = time.perf_counter()
        img = renderer.render(pose)
        t2 = time.perf_counter()
    except (ValueError, FileNotFoundError) as exc:
        print(f"omniservo sim camera: {exc}", file=sys.stderr)
        return 2
    if args.landmarks and len(scene.landmarks):
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        uv, vis = renderer.project_points(pose, scene.landmarks)
        for u, v in uv[vis]:
            cv2.circle(img, (int(round(u)), int(round(v))), 3, (0, 0, 255), 1, cv2.LINE_AA)
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        print(f"omniservo sim camera: folder {out.parent} does not exist", file=sys.stderr)
        return 2
    if not cv2.imwrite(str(out), img):
        print(f"omniservo sim camera: could not write {out} (unknown image extension?)", file=sys.stderr)
        return 2
    cam = renderer.camera
    print(
        f"rendered {cam.width}x{cam.height} from pose x={pose[0]:.3f} m y={pose[1]:.3f} m "
        f"theta={pose[2]:.4f} rad ({math.degrees(pose[2]):.1f} deg) in scenario {scenario.name!r} "
        f"with camera {Path(cam.source).stem!r}: scene + rays {t1 - t0:.2f} s, "
        f"frame {1000 * (t2 - t1):.1f} ms "
        f"-> {out}"
    )
    return 0
