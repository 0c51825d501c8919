"""``omniservo camera``: bring up a new omnidirectional camera.

    omniservo camera calibrate IMAGES... --board COLSxROWS --square METRES [--out CAM.yaml] [--show DIR]
                               [--json] [--no-reject] [--distortion auto|none|tangential|radial|full]
                               [--parabolic]
    omniservo camera calibrate --corners FILE [--board COLSxROWS] [--square METRES] [--out CAM.yaml] ...
    omniservo camera mask IMAGE [--calib CAM.yaml] [--out CAM.yaml] [--show PNG] [--margin PX] [--json]
    omniservo camera check --source DEVICE|FILE|FOLDER [--seconds S] [--calib CAM.yaml] [--save PNG]
                           [--json]

Exit codes: 0 done (warnings may have been printed), 2 bad input (a one-line error naming the file or
option and what was expected; nothing written), 1 the calibration itself failed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

BAD_INPUT, FAILED = 2, 1
#: The perspective-view search (seconds per picture) is given up when the first this many pictures it
#: tries all give nothing (a wrong --board, or pictures without a board, need not cost that for each).
GIVE_UP_AFTER = 3


class InputError(ValueError):
    """Bad input: a file, folder or option that cannot be used (exit code 2)."""


def register(subparsers) -> None:
    p = subparsers.add_parser("camera", help="calibrate a new omnicamera, find its valid annulus, check it",
                              description="Camera bring-up: calibration from checkerboard pictures, the "
                                          "mirror's valid annulus, and what a live camera delivers.")
    sub = p.add_subparsers(dest="camera_command", metavar="ACTION")

    c = sub.add_parser("calibrate", help="calibrate from checkerboard pictures (Mei's unified model)",
                       description="Find the checkerboard's inner corners in each picture (or read them "
                                   "from --corners), fit Mei's unified model with cv2.omnidir.calibrate, "
                                   "drop outliers and fit again, and report, check and save the result.")
    c.add_argument("images", nargs="*", metavar="IMAGES",
                   help="pictures of the board (files, or folders of them), all from the same camera")
    c.add_argument("--board", default=None, metavar="COLSxROWS",
                   help="inner corners per row x rows, as OpenCV counts them (a board of 7 x 8 squares is "
                        "6x7); required with IMAGES")
    c.add_argument("--square", default=None, metavar="METRES",
                   help="side of one square (m); required with IMAGES")
    c.add_argument("--corners", default=None, metavar="FILE",
                   help="use the corners in FILE instead of detecting them: the project's corner file "
                        "(docs/design.md) or an OpenCV FileStorage (YAML/XML) with objectPoints, "
                        "imagePoints and imageSize")
    c.add_argument("--out", default=None, metavar="CAM.yaml",
                   help="write the calibration (the project's camera YAML, with the valid annulus), "
                        "CAM.omnidir.yaml (OpenCV omnidir FileStorage) and CAM.corners.yaml (the corners)")
    c.add_argument("--show", default=None, metavar="DIR",
                   help="write pictures into DIR: each picture with its detected and re-projected corners, "
                        "and coverage.png (all corners over the annulus)")
    c.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    c.add_argument("--no-reject", action="store_true",
                   help="keep every corner and view (no outlier rounds): the plain cv2.omnidir.calibrate fit")
    c.add_argument("--distortion", default="auto", choices=["auto", "none", "tangential", "radial", "full"],
                   help="which radial-tangential distortion terms are free: none, tangential (p1, p2), "
                        "radial (k1, k2), full (all four, OpenCV's default), or auto (the default): the "
                        "outlier rounds with all four, then the simplest model the corners do not reject "
                        "(a likelihood-ratio test; the table shows how they compared). Radial terms and xi "
                        "trade off almost exactly, so xi is determined only with k1 held at 0")
    c.add_argument("--parabolic", action="store_true",
                   help="the mirror is a paraboloid seen through an orthographic (telecentric) lens: fix "
                        "xi = 1 (xi, the focal length and the radial distortion are nearly "
                        "interchangeable; see docs/design.md)")
    c.set_defaults(func=_calibrate)

    m = sub.add_parser("mask", help="find the valid annulus (mirror rim, central blind spot) in a picture",
                       description="Find the mirror's outer rim, the central blind spot and their common "
                                   "centre in one picture; with --calib, their distance from the calibrated "
                                   "principal point, and --out writes r_min / r_max into a calibration.")
    m.add_argument("image", metavar="IMAGE", help="one picture from the camera")
    m.add_argument("--calib", default=None, metavar="CAM.yaml",
                   help="the camera's calibration (project YAML, OpenCV omnidir, Kalibr, or a name in "
                        "config/cameras/)")
    m.add_argument("--out", default=None, metavar="CAM.yaml",
                   help="write the calibration of --calib with the found r_min / r_max (the project's "
                        "camera YAML; may be the --calib file itself when that is one)")
    m.add_argument("--show", default=None, metavar="PNG", help="draw the circles and centres into PNG")
    m.add_argument("--margin", type=float, default=2.0, metavar="PX",
                   help="pixels kept off each boundary (they mix both sides); default 2")
    m.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    m.set_defaults(func=_mask)

    k = sub.add_parser("check", help="what the camera really delivers: size, rate, drops, jitter, exposure",
                       description="Read frames from a camera, video file or folder for a while and report "
                                   "the resolution, frame rate, dropped and repeated frames, frame-interval "
                                   "jitter and exposure; save one frame with the annulus and the horizon.")
    k.add_argument("--source", required=True, metavar="DEVICE|FILE|FOLDER",
                   help="a camera (index or /dev/videoN), a video file or a folder of images")
    k.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="how long to read (s): of wall time from a camera (default 5), of stream time from "
                        "a file or folder (default: all of it)")
    k.add_argument("--calib", default=None, metavar="CAM.yaml",
                   help="the camera's calibration: draws its annulus and horizon, checks the frame size")
    k.add_argument("--save", default="camera_check.png", metavar="PNG",
                   help="where to save the annotated frame (default camera_check.png)")
    k.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    k.set_defaults(func=_check)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


# ----------------------------------------------------------------------------------------------- shared
def _run(what: str, impl, args: argparse.Namespace) -> int:
    from vision.annulus import AnnulusError
    from vision.calibrate import CalibrationFailed, CornerFileError
    from vision.camera import CalibrationError
    from vision.sources import SourceError

    try:
        return impl(args)
    except (InputError, CornerFileError, CalibrationError, SourceError, AnnulusError,
            FileNotFoundError) as exc:
        code = BAD_INPUT
        msg = exc
    except CalibrationFailed as exc:
        code = FAILED
        msg = exc
    except OSError as exc:  # cannot write an output
        code = FAILED
        msg = exc
    text = str(msg).strip().splitlines()[0] if str(msg).strip() else type(msg).__name__
    print(f"omniservo camera {what}: error: {text}", file=sys.stderr)
    return code


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _read_gray(path: Path):
    import cv2

    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: not a readable image (expected PNG, JPEG, BMP, TIFF, PGM/PPM)")
    return img


def _load_camera(spec: str):
    from omniservo.paths import resolve_config
    from vision.camera import load_calibration

    path = Path(spec)
    if not path.is_file():
        try:
            path = resolve_config(spec, "cameras")
        except FileNotFoundError:
            raise InputError(f"calibration {spec}: no such file (nor a name in config/cameras/)") from None
    return path, load_calibration(path)


def _atomic_write(path: Path, write) -> None:
    """``write(tmp_path)`` then rename onto ``path`` (a reader never sees half a file)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _camera_yaml(camera, extra: dict | None = None, header: str = "") -> str:
    import yaml

    d = camera.to_dict()
    if extra:
        d.update(extra)
    return header + yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110)


def _horizon(camera, n: int = 360):
    """Pixels of the horizon (body-frame rays at zero elevation), (n, 2), and their validity."""
    import numpy as np

    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    rays = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
    from dataclasses import replace

    free = replace(camera, r_min=0.0, r_max=math.inf, width=0, height=0)
    return free.project_body(rays)


def _horizon_radius(camera) -> float:
    import numpy as np

    px, ok = _horizon(camera)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.hypot(px[ok, 0] - camera.cx, px[ok, 1] - camera.cy)))


def _num(v: float) -> float | None:
    """A float for JSON: None when not finite."""
    return float(v) if v is not None and math.isfinite(v) else None


def _fmt(v: float, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.1f}"


# -------------------------------------------------------------------------------------------- calibrate
def _calibrate(args: argparse.Namespace) -> int:
    return _run("calibrate", _calibrate_impl, args)


def _image_list(specs: list[str]) -> list[Path]:
    from vision.sources import IMAGE_SUFFIXES

    out: list[Path] = []
    for s in specs:
        p = Path(s)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise InputError(f"{p}: no images in this folder (expected {', '.join(IMAGE_SUFFIXES)})")
            out += files
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    seen: set[str] = set()
    for p in out:
        key = str(p.resolve())
        if key in seen:
            raise InputError(f"{p}: given twice (each picture once)")
        seen.add(key)
    return out


def _parse_square(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and 0 < v <= 10):
        raise InputError(f"--square {text!r}: expected the side of one square in metres (e.g. 0.04)")
    return v


def _calibrate_impl(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    import cv2
    import numpy as np

    from vision import calibrate as cb
    from vision.annulus import AnnulusError, find_annulus, radii_about
    from vision.camera import UnifiedCamera

    size_wh = None
    try:
        dims = cb.parse_board(args.board) if args.board is not None else None
    except ValueError as exc:
        raise InputError(str(exc)) from None
    square = _parse_square(args.square)
    if args.out:
        out = Path(args.out)
        if out.suffix.lower() not in (".yaml", ".yml"):
            raise InputError(f"--out {out}: expected a .yaml file name")
        if not out.parent.is_dir():
            raise InputError(f"--out {out}: the folder {out.parent} does not exist")
    if args.show and Path(args.show).exists() and not Path(args.show).is_dir():
        raise InputError(f"--show {args.show}: not a folder")
    warnings: list[str] = []
    images: dict[str, np.ndarray] = {}  # name -> grey picture
    detections: list[cb.Detection] = []
    annulus = None
    t_start = time.monotonic()

    if args.corners is not None:
        if args.images:
            raise InputError("give either IMAGES or --corners, not both")
        board_arg = None
        if dims is not None:
            board_arg = cb.BoardSpec(dims[0], dims[1], square) if square is not None else dims
        cs = cb.read_corner_file(args.corners, board_arg)
        if square is not None and dims is None:
            side = cs.board.square if cs.board is not None else cb.square_of(cs.views[0].object_points)
            if not math.isclose(side, square, rel_tol=1e-6):
                raise InputError(f"{args.corners}: the file's squares are {side:g} (board units); --square "
                                 f"says {square:g}")
        views = cs.views
        board = cs.board
        size_wh = cs.image_size
        kind = "OpenCV FileStorage" if cs.kind == "opencv" else "omniservo"
        source = f"corner file {args.corners} ({kind})"
        # pictures named in the file, next to it: backgrounds for --show and the annulus
        base = Path(args.corners).parent
        for v in views:
            p = base / v.name
            if p.is_file():
                img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
                if img is not None and (size_wh is None or img.shape[::-1] == tuple(size_wh)):
                    images[v.name] = img
        if size_wh is None:
            if images:
                h, w = next(iter(images.values())).shape
                size_wh = (w, h)
            else:
                raise InputError(f"{args.corners}: no image size (expected 'imageSize' or 'image_width' / "
                                 "'image_height')")
        if len(views) < cb.MIN_VIEWS:
            raise InputError(f"{args.corners}: {len(views)} view(s); at least {cb.MIN_VIEWS} are needed")
    else:
        if not args.images:
            raise InputError("no pictures: give IMAGES (files or folders) or --corners FILE")
        if dims is None:
            raise InputError("--board COLSxROWS is required with IMAGES (inner corners: a board of 7 x 8 "
                             "squares is 6x7)")
        if square is None:
            raise InputError("--square METRES is required with IMAGES (the side of one square)")
        board = cb.BoardSpec(dims[0], dims[1], square)
        paths = _image_list(args.images)
        first = None
        for p in paths:
            img = _read_gray(p)
            if first is None:
                first = (p, img.shape)
            elif img.shape != first[1]:
                raise InputError(f"{p}: {img.shape[1]}x{img.shape[0]} px; expected "
                                 f"{first[1][1]}x{first[1][0]} like {first[0]} (all pictures from one "
                                 "camera)")
            images[str(p)] = img
        h, w = first[1]
        size_wh = (w, h)
        source = f"{len(paths)} picture(s)"
        views = []

    # the valid annulus, from the pictures (their pixel-wise maximum: the ring is bright in all of them)
    if images:
        try:
            annulus = find_annulus(np.max(np.stack(list(images.values())), axis=0))
        except AnnulusError as exc:
            warnings.append(f"no valid annulus found in the pictures ({exc}); run 'omniservo camera mask'")
    ring = None if annulus is None else (annulus.cx, annulus.cy, annulus.r_inner, annulus.r_outer)

    if args.corners is None:
        names = list(images)
        t0 = time.monotonic()
        for i, name in enumerate(names):
            t = time.monotonic()
            d = cb.detect_board(images[name], board, name=name, ring=ring)
            detections.append(d)
            _progress(f"[{i + 1:>3}/{len(names)}] {name}: " + (
                f"{int(d.keep.sum())} corners ({d.method})" if d.found else d.reason)
                + f"  {time.monotonic() - t:.2f} s")
        missing = [i for i, d in enumerate(detections) if not d.found and d.reason.startswith("no ")]
        if missing:
            # again on perspective views about board-like places, with a rough camera: a first fit when
            # enough boards were found, else xi = 1 and gamma from the rim
            guess = None
            found = [d.view(board) for d in detections if d.found]
            if len(found) >= cb.MIN_VIEWS:
                try:
                    guess = cb.calibrate(found, size_wh, reject=False, distortion="none").camera
                except cb.CalibrationFailed:
                    guess = None
            if guess is None and annulus is not None:
                guess = UnifiedCamera(xi=1.0, fx=0.7 * annulus.r_outer, fy=0.7 * annulus.r_outer,
                                      cx=annulus.cx, cy=annulus.cy)
            if guess is not None:
                _progress(f"again on perspective views, {len(missing)} picture(s)")
                tried = recovered = 0
                for i in missing:
                    if tried >= GIVE_UP_AFTER and not recovered:
                        _progress(f"  none of the first {tried} gave a board: not trying the other "
                                  f"{len(missing) - tried}")
                        break
                    name = names[i]
                    t = time.monotonic()
                    d = cb.detect_board(images[name], board, name=name, ring=ring, guess=guess,
                                        whole_image=False)
                    tried += 1
                    if d.found:
                        recovered += 1
                        detections[i] = d
                    _progress(f"[{i + 1:>3}/{len(names)}] {name}: " + (
                        f"{int(d.keep.sum())} corners ({d.method})" if d.found else "nothing on perspective "
                        "views") + f"  {time.monotonic() - t:.2f} s")
        _progress(f"detection: {sum(d.found for d in detections)} of {len(names)} pictures, "
                  f"{time.monotonic() - t0:.1f} s")
        views = [d.view(board) for d in detections if d.found]
        n_found = len(views)
        if n_found == 0:
            raise InputError(f"a {board.cols}x{board.rows} board was found in none of the {len(names)} "
                             "picture(s): check --board (inner corners, COLSxROWS: a board of 7 x 8 squares "
                             "is 6x7) and that the whole board is in view")
        if n_found < cb.MIN_VIEWS:
            raise InputError(f"a {board.cols}x{board.rows} board was found in {n_found} of {len(names)} "
                             f"picture(s); at least {cb.MIN_VIEWS} are needed (check --board, or take more "
                             "pictures)")

    t_fit = time.monotonic()
    flags = cv2.omnidir.CALIB_FIX_XI if args.parabolic else 0
    cal = cb.calibrate(views, size_wh, reject=not args.no_reject, flags=flags, distortion=args.distortion,
                       progress=_progress)
    fit_s = time.monotonic() - t_fit
    cam = cal.camera
    ann_info = None
    if annulus is not None:
        try:
            r_min, r_max = radii_about(annulus, cam.cx, cam.cy)
            cam = replace(cam, r_min=r_min, r_max=r_max)
            ann_info = {**annulus.to_dict(), "about_principal_point": {"r_min": r_min, "r_max": r_max},
                        "centre_offset_px": math.hypot(annulus.cx - cam.cx, annulus.cy - cam.cy)}
        except AnnulusError as exc:
            warnings.append(f"the valid annulus does not fit about the principal point: {exc}")
    elif args.corners is not None:
        warnings.append("no pictures, so no valid annulus: run 'omniservo camera mask IMAGE --calib CAM.yaml "
                        "--out CAM.yaml'")
    checks = cb.check_calibration(cal, cam)
    warnings += checks.warnings
    horizon = _horizon_radius(cam)

    # outputs: computed first, written last (nothing is written when anything above failed)
    written: list[str] = []
    if args.out:
        out = Path(args.out)
        stem = out.with_suffix("")
        omni = Path(f"{stem}.omnidir.yaml")
        corners_out = Path(f"{stem}.corners.yaml")
        info = {"calibration": {
            "tool": "omniservo camera calibrate", "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "source": source, "views": len(cal.used_views), "corners": cal.corners_used,
            "rms_px": round(cal.rms, 5),
            "std_errors": {k: (round(v, 6) if math.isfinite(v) else None) for k, v in cal.std.items()},
            "board": None if board is None else {"cols": board.cols, "rows": board.rows,
                                                 "square": board.square},
            "xi_fixed": bool(args.parabolic), "distortion": cal.distortion,
            "distortion_chosen_by": "auto" if args.distortion == "auto" else "--distortion"}}
        header = ("# Written by omniservo camera calibrate. Mounting (yaw, height) are defaults: set them "
                  "for your robot.\n")
        _atomic_write(out, lambda p: p.write_text(_camera_yaml(cam, info, header), encoding="utf-8"))
        written.append(str(out))

        def write_omni(p: Path) -> None:
            fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
            fs.write("camera_matrix", cam.K)
            fs.write("distortion_coefficients", cam.distortion.reshape(1, 4))
            fs.write("xi", float(cam.xi))
            fs.write("image_width", int(size_wh[0]))
            fs.write("image_height", int(size_wh[1]))
            fs.write("rms", float(cal.rms))
            fs.release()

        _atomic_write(omni, write_omni)
        written.append(str(omni))
        if board is not None and all(np.all(v.ids >= 0) for v in cal.used_views):
            named = []
            for v in views:
                name = v.name
                if Path(name).is_file():
                    name = os.path.relpath(Path(name).resolve(), out.parent.resolve())
                named.append(cb.View(name, v.image_points, v.object_points, v.ids, v.source))
            _atomic_write(corners_out, lambda p: cb.write_corner_file(p, named, board, size_wh))
            written.append(str(corners_out))
    pictures: list[str] = []
    if args.show:
        pictures = _calibration_pictures(Path(args.show), images, size_wh, board, views, detections, cal, cam,
                                         checks)

    summary = {
        "source": source,
        "board": None if board is None else {"cols": board.cols, "rows": board.rows, "square": board.square},
        "image_size": list(size_wh),
        "images": {"given": len(images) if args.corners is None else len(views),
                   "found": len(views),
                   "not_found": [{"image": d.name, "reason": d.reason} for d in detections if not d.found],
                   "used": len(cal.used_views),
                   "rejected": [{"image": r.name, "reason": r.dropped} for r in cal.views if r.used == 0]},
        "corners": {"given": cal.corners_given, "used": cal.corners_used,
                    "dropped_in_detection": {d.name: d.dropped for d in detections if d.found and d.dropped}},
        "rms_px": cal.rms,
        "first_fit_rms_px": cal.first_rms,
        "per_image": [{"image": r.name, "corners": r.corners, "used": r.used,
                       "rms_px": r.rms if math.isfinite(r.rms) else None, "source": r.source,
                       "dropped": r.dropped} for r in cal.views],
        "camera": {"xi": cam.xi, "fx": cam.fx, "fy": cam.fy, "skew": cam.skew, "cx": cam.cx, "cy": cam.cy,
                   "distortion": [cam.k1, cam.k2, cam.p1, cam.p2], "width": cam.width, "height": cam.height,
                   "r_min": cam.r_min, "r_max": cam.r_max if math.isfinite(cam.r_max) else None,
                   "horizon_radius_px": horizon},
        "std_errors": {k: (v if math.isfinite(v) else None) for k, v in cal.std.items()},
        "corr_xi_fx": cal.corr_xi_gamma if math.isfinite(cal.corr_xi_gamma) else None,
        "xi_fixed": bool(args.parabolic),
        "fixed": list(cal.fixed),
        "distortion": {
            "model": cal.distortion, "chosen_by": "auto" if args.distortion == "auto" else "--distortion",
            "note": cal.model_note or None,
            "comparison": [{"model": m.model, "free": list(m.free), "rms_px": _num(m.rms),
                            "likelihood_ratio": _num(m.lr), "terms": m.q, "p": _num(m.p),
                            "rms_gain_of_full": _num(m.gain), "chosen": m.chosen,
                            "xi": None if m.camera is None else m.camera.xi,
                            "xi_std": _num(m.std.get("xi", math.nan)),
                            "fx": None if m.camera is None else m.camera.fx,
                            "failed": m.failed or None} for m in cal.models]},
        "annulus": ann_info,
        "checks": {"lift_reproject_max_px": checks.lift_max_px, "lift_failed": checks.lift_failed,
                   "opencv_vs_omniservo_max_px": checks.opencv_max_px, "coverage": checks.coverage,
                   "coverage_rings": checks.coverage_rings, "coverage_min": cb.COVERAGE_WARN,
                   "at_bound": checks.at_bound},
        "dropped": cal.dropped,
        "fits_after_first": cal.rounds,
        "warnings": warnings,
        "written": written,
        "pictures": pictures,
        "seconds": {"total": time.monotonic() - t_start, "fit": fit_s},
    }
    if args.json:
        print(json.dumps(summary, default=float))
        return 0
    _print_calibration(summary, cal, cam, board)
    return 0


def _print_calibration(s: dict, cal, cam, board) -> None:
    from vision import calibrate as cb

    print(f"camera calibrate: {s['source']}" + ("" if board is None else f", board {board.label()}"))
    print()
    width = max([len(Path(r.name).name) for r in cal.views] + [5])
    print(f"  {'image':<{width}}  {'corners':>7}  {'used':>4}  {'RMS px':>7}  how / note")
    for r in cal.views:
        rms = f"{r.rms:7.3f}" if math.isfinite(r.rms) else "      -"
        print(f"  {Path(r.name).name:<{width}}  {r.corners:>7}  {r.used:>4}  {rms}  {r.source}"
              + (f"; {r.dropped}" if r.dropped else ""))
    for nf in s["images"]["not_found"]:
        print(f"  {Path(nf['image']).name:<{width}}  {'-':>7}  {'-':>4}  {'-':>7}  {nf['reason']}")
    im = s["images"]
    print()
    print(f"  pictures/views: {im['given']} given, {im['found']} with a board, {len(im['not_found'])} "
          f"without, {im['used']} used, {len(im['rejected'])} rejected by the fit")
    print(f"  corners: {s['corners']['used']} used of {s['corners']['given']}; fits after the first: "
          f"{s['fits_after_first']}")
    print(f"  RMS {s['rms_px']:.4f} px (first fit, every corner: {s['first_fit_rms_px']:.4f} px)")
    print()
    std = cal.std
    print(f"  {'parameter':<10} {'value':>12} {'std error':>10}")
    for name, v in (("xi", cam.xi), ("fx", cam.fx), ("fy", cam.fy), ("skew", cam.skew), ("cx", cam.cx),
                    ("cy", cam.cy), ("k1", cam.k1), ("k2", cam.k2), ("p1", cam.p1), ("p2", cam.p2)):
        e = std.get(name, math.nan)
        fixed = name in s["fixed"]
        print(f"  {name:<10} {v:>12.6g} {'fixed' if fixed else _fmt(e, 3):>10}")
    if s["corr_xi_fx"] is not None and not s["xi_fixed"]:
        print(f"  correlation of xi and fx: {s['corr_xi_fx']:+.4f}")
    dist = s["distortion"]
    if dist["comparison"]:
        print()
        print(f"  {'distortion':<11} {'free':<15} {'RMS px':>8} {'full: RMS':>9} {'LR':>8} {'p':>7}  "
              f"{'xi ± std error':<18}")
        for m in cal.models:
            if m.failed:
                print(f"  {m.model:<11} {', '.join(m.free) or '-':<15} not fitted: {m.failed}")
                continue
            gain = "" if m.model == "full" else f"-{100 * m.gain:.2f} %"
            lr = "" if m.model == "full" else _fmt(m.lr, 3)
            p = "" if m.model == "full" else cb.p_text(m.p).removeprefix("p = ").replace("p < ", "<")
            xi = f"{m.camera.xi:.4f} ± {_fmt(m.std.get('xi', math.nan), 2)}"
            print(f"  {m.model:<11} {', '.join(m.free) or '-':<15} {m.rms:>8.5f} {gain:>9} {lr:>8} {p:>7}  "
                  f"{xi:<18}" + ("  <- chosen" if m.chosen else ""))
    if dist["note"]:
        print(f"  {dist['note']}")
    elif dist["chosen_by"] == "--distortion":
        print(f"  distortion: {dist['model']} (--distortion)")
    print(f"  horizon radius {s['camera']['horizon_radius_px']:.2f} px about the principal point")
    a = s["annulus"]
    if a is not None:
        pp = a["about_principal_point"]
        print(f"  annulus: ring centre ({a['cx']:.2f}, {a['cy']:.2f}), {a['centre_offset_px']:.2f} px from "
              f"the principal point; blind spot {a['r_inner']:.1f} px, rim {a['r_outer']:.1f} px; about the "
              f"principal point r_min {pp['r_min']:.1f}, r_max {pp['r_max']:.1f} px")
    ck = s["checks"]
    rings = " / ".join(f"{100 * x:.0f}" for x in ck["coverage_rings"])
    print(f"  checks: lift and re-project max {ck['lift_reproject_max_px']:.2g} px ({ck['lift_failed']} "
          f"corners do not lift); omniservo vs OpenCV projection max "
          f"{ck['opencv_vs_omniservo_max_px']:.2g} px")
    print(f"  coverage {100 * ck['coverage']:.0f} % of the annulus (rings, inner to outer: {rings} %; a "
          f"warning below {100 * ck['coverage_min']:.0f} %)")
    for line in s["dropped"]:
        print(f"  dropped: {line}")
    for w in s["warnings"]:
        print(f"  warning: {w}")
    for f in s["written"]:
        print(f"  wrote {f}")
    if s["pictures"]:
        print(f"  pictures: {len(s['pictures'])} in {Path(s['pictures'][0]).parent}")


def _calibration_pictures(folder: Path, images: dict, size_wh, board, views, detections, cal, cam,
                          checks) -> list[str]:
    """Each picture with its detected (green circles) and re-projected (red crosses) corners, dropped
    corners (yellow), the annulus; and coverage.png."""
    import cv2
    import numpy as np

    from vision.calibrate import COVERAGE_RINGS, COVERAGE_SECTORS

    folder.mkdir(parents=True, exist_ok=True)
    w, h = size_wh
    out: list[str] = []
    poses = {v.name: (rv, tv) for v, rv, tv in zip(cal.used_views, cal.rvecs, cal.tvecs, strict=True)}
    used_ids = {v.name: set(v.ids.tolist()) for v in cal.used_views}
    results = {r.name: r for r in cal.views}

    def canvas(name: str):
        g = images.get(name)
        if g is None:
            g = np.zeros((h, w), np.uint8)
        return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)

    def annulus(img) -> None:
        c = (int(round(cam.cx * 16)), int(round(cam.cy * 16)))
        for r in (cam.r_min, cam.r_max):
            if math.isfinite(r) and r > 0:
                cv2.circle(img, c, int(round(r * 16)), (255, 160, 0), 1, cv2.LINE_AA, 4)

    def pt(p) -> tuple[int, int]:
        return int(round(p[0])), int(round(p[1]))

    by_name = {d.name: d for d in detections}
    items = [(v.name, v) for v in views] + [(d.name, None) for d in detections if not d.found]
    for k, (name, v) in enumerate(items):
        img = canvas(name)
        annulus(img)
        r = results.get(name)
        label = f"{Path(name).name}: "
        if v is None:
            label += by_name[name].reason
        else:
            det = by_name.get(name)
            allpts = det.corners if det is not None and det.corners is not None else v.image_points
            allids = np.arange(len(allpts)) if det is not None and det.corners is not None else v.ids
            pose = poses.get(name)
            rep = None
            if pose is not None and board is not None and np.all(allids >= 0):
                obj = board.object_points(allids)
                rep, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(obj.reshape(-1, 1, 3)),
                                                   pose[0].reshape(3, 1), pose[1].reshape(3, 1), cal.camera.K,
                                                   float(cal.camera.xi),
                                                   np.ascontiguousarray(cal.camera.distortion.reshape(1, 4)))
                rep = rep.reshape(-1, 2)
            elif pose is not None:
                rep, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(v.object_points.reshape(-1, 1, 3)),
                                                   pose[0].reshape(3, 1), pose[1].reshape(3, 1), cal.camera.K,
                                                   float(cal.camera.xi),
                                                   np.ascontiguousarray(cal.camera.distortion.reshape(1, 4)))
                rep = rep.reshape(-1, 2)
                allpts, allids = v.image_points, np.arange(len(v.image_points))
            used = used_ids.get(name, set())
            for i, (p, gid) in enumerate(zip(allpts, allids, strict=True)):
                ok = (gid in used) if np.all(allids >= 0) and board is not None else pose is not None
                cv2.circle(img, pt(p), 4, (0, 220, 0) if ok else (0, 220, 255), 1, cv2.LINE_AA)
                if rep is not None:
                    q = rep[i]
                    cv2.drawMarker(img, pt(q), (0, 0, 255), cv2.MARKER_CROSS, 7, 1)
                    # the error, drawn 10 times longer
                    e = (q - p) * 10.0
                    cv2.line(img, pt(p), pt(p + e), (255, 0, 255), 1, cv2.LINE_AA)
            if r is not None and math.isfinite(r.rms):
                label += f"RMS {r.rms:.3f} px, {r.used} of {r.corners} corners"
            else:
                label += f"dropped: {r.dropped if r is not None else ''}"
        cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(img, "o detected (yellow: dropped)  + re-projected  - error x10", (8, h - 10),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        f = folder / f"{k:03d}_{Path(name).stem}.png"
        if not cv2.imwrite(str(f), img):
            raise OSError(f"{f}: cannot write the picture")
        out.append(str(f))

    # coverage: the cells of the annulus with no corner in red, every used corner as a dot
    if images:
        bg = (np.max(np.stack(list(images.values())), axis=0) * 0.5).astype(np.uint8)
    else:
        bg = np.zeros((h, w), np.uint8)
    img = cv2.cvtColor(bg, cv2.COLOR_GRAY2BGR)
    r_min = cam.r_min
    r_max = cam.r_max if math.isfinite(cam.r_max) else min(cam.cx, cam.cy, w - 1 - cam.cx, h - 1 - cam.cy)
    yy, xx = np.mgrid[0:h, 0:w]
    rr = np.hypot(xx - cam.cx, yy - cam.cy)
    aa = np.mod(np.arctan2(yy - cam.cy, xx - cam.cx), 2 * math.pi)
    inside = (rr >= r_min) & (rr <= r_max)
    ri = np.clip(((rr - r_min) / (r_max - r_min) * COVERAGE_RINGS).astype(int), 0, COVERAGE_RINGS - 1)
    si = np.clip((aa / (2 * math.pi) * COVERAGE_SECTORS).astype(int), 0, COVERAGE_SECTORS - 1)
    empty = inside & (checks.counts[ri, si] == 0)
    img[empty] = (0.5 * img[empty] + np.array([0, 0, 110])).astype(np.uint8)
    c16 = (int(round(cam.cx * 16)), int(round(cam.cy * 16)))
    for j in range(COVERAGE_RINGS + 1):
        cv2.circle(img, c16, int(round((r_min + (r_max - r_min) * j / COVERAGE_RINGS) * 16)), (255, 160, 0),
                   1, cv2.LINE_AA, 4)
    for j in range(COVERAGE_SECTORS):
        a = 2 * math.pi * j / COVERAGE_SECTORS
        p0 = (cam.cx + r_min * math.cos(a), cam.cy + r_min * math.sin(a))
        p1 = (cam.cx + r_max * math.cos(a), cam.cy + r_max * math.sin(a))
        cv2.line(img, pt(p0), pt(p1), (255, 160, 0), 1, cv2.LINE_AA)
    rng = np.random.default_rng(0)
    for v in cal.used_views:
        col = tuple(int(x) for x in rng.integers(80, 256, 3))
        for p in v.image_points:
            cv2.circle(img, pt(p), 2, col, -1, cv2.LINE_AA)
    hp, hok = _horizon(cam)
    hp = hp[hok]
    if len(hp) > 2:
        cv2.polylines(img, [np.round(hp).astype(np.int32).reshape(-1, 1, 2)], True, (0, 255, 255), 1,
                      cv2.LINE_AA)
    cv2.putText(img, f"coverage {100 * checks.coverage:.0f} % of the annulus ({COVERAGE_RINGS} rings x "
                     f"{COVERAGE_SECTORS} sectors; red: no corner)  yellow: horizon",
                (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    f = folder / "coverage.png"
    if not cv2.imwrite(str(f), img):
        raise OSError(f"{f}: cannot write the picture")
    out.append(str(f))
    return out


# ------------------------------------------------------------------------------------------------- mask
def _mask(args: argparse.Namespace) -> int:
    return _run("mask", _mask_impl, args)


def _calib_format(path: Path) -> str:
    head = path.read_bytes()[:256].decode("utf-8", errors="replace").lstrip()
    if head.startswith("%YAML") or head.startswith("<?xml") or head.startswith("<opencv_storage"):
        return "OpenCV omnidir"
    return "project" if "model:" in path.read_text(encoding="utf-8", errors="replace") else "Kalibr"


def _mask_impl(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import cv2

    from vision.annulus import find_annulus, radii_about

    if not (math.isfinite(args.margin) and 0 <= args.margin <= 50):
        raise InputError(f"--margin {args.margin}: expected 0..50 px")
    img_path = Path(args.image)
    gray = _read_gray(img_path)
    h, w = gray.shape
    camera = calib_path = None
    if args.calib is not None:
        calib_path, camera = _load_camera(args.calib)
        if camera.width and camera.height and (camera.width, camera.height) != (w, h):
            raise InputError(f"{img_path}: {w}x{h} px; the calibration {calib_path} is for "
                             f"{camera.width}x{camera.height}")
    if args.out is not None:
        if camera is None:
            raise InputError("--out needs --calib: the annulus is written into a calibration file")
        out = Path(args.out)
        if out.suffix.lower() not in (".yaml", ".yml"):
            raise InputError(f"--out {out}: expected a .yaml file name")
        if out.exists() and out.resolve() == calib_path.resolve() and _calib_format(calib_path) != "project":
            raise InputError(f"--out {out}: that is the {_calib_format(calib_path)} file given as --calib; "
                             "the project's camera YAML would replace it: give another name")
    ann = find_annulus(gray, margin=float(args.margin))
    result: dict = {"image": str(img_path), "size": [w, h], **ann.to_dict()}
    new_cam = None
    if camera is not None:
        d = math.hypot(ann.cx - camera.cx, ann.cy - camera.cy)
        r_min, r_max = radii_about(ann, camera.cx, camera.cy)
        result.update(calib=str(calib_path), principal_point=[camera.cx, camera.cy], centre_offset_px=d,
                      about_principal_point={"r_min": r_min, "r_max": r_max})
        new_cam = replace(camera, r_min=r_min, r_max=r_max, width=camera.width or w,
                          height=camera.height or h)
    written = []
    if args.out is not None:
        out = Path(args.out)
        text = _annulus_yaml(calib_path, new_cam)
        _atomic_write(out, lambda p: p.write_text(text, encoding="utf-8"))
        written.append(str(out))
    if args.show:
        img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)

        def circle(cx, cy, r, col, thick=1):
            cv2.circle(img, (int(round(cx * 16)), int(round(cy * 16))), int(round(r * 16)), col, thick,
                       cv2.LINE_AA, 4)

        circle(ann.cx, ann.cy, ann.r_inner, (0, 255, 0))
        circle(ann.cx, ann.cy, ann.r_outer, (0, 255, 0))
        for c in (ann.inner_centre, ann.outer_centre):
            cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), (0, 200, 255), cv2.MARKER_TILTED_CROSS,
                           8, 1)
        cv2.drawMarker(img, (int(round(ann.cx)), int(round(ann.cy))), (0, 255, 0), cv2.MARKER_CROSS, 14, 1)
        label = f"ring ({ann.cx:.1f}, {ann.cy:.1f}) r {ann.r_inner:.1f} .. {ann.r_outer:.1f} px"
        if new_cam is not None:
            circle(new_cam.cx, new_cam.cy, new_cam.r_min, (255, 160, 0))
            circle(new_cam.cx, new_cam.cy, new_cam.r_max, (255, 160, 0))
            cv2.drawMarker(img, (int(round(new_cam.cx)), int(round(new_cam.cy))), (255, 0, 255),
                           cv2.MARKER_CROSS, 14, 1)
            label += f"; principal point {result['centre_offset_px']:.2f} px away"
        cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(img, "green: found ring  blue: r_min / r_max about the principal point (magenta)",
                    (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        if not cv2.imwrite(str(args.show), img):
            raise OSError(f"{args.show}: cannot write the picture")
        written.append(str(args.show))
    result["written"] = written
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"camera mask: {img_path} ({w}x{h})")
    print(f"  ring centre      ({ann.cx:.2f}, {ann.cy:.2f}) px")
    print(f"  blind spot       r {ann.r_inner:.2f} px (centre ({ann.inner_centre[0]:.2f}, "
          f"{ann.inner_centre[1]:.2f}), fit rms {ann.inner_rms:.2f} px, {100 * ann.inner_support:.0f} % of "
          "azimuths)")
    print(f"  mirror rim       r {ann.r_outer:.2f} px (centre ({ann.outer_centre[0]:.2f}, "
          f"{ann.outer_centre[1]:.2f}), fit rms {ann.outer_rms:.2f} px, {100 * ann.outer_support:.0f} % of "
          "azimuths)")
    print(f"  concentricity    {ann.concentricity:.2f} px between the two centres")
    print(f"  valid annulus    r_min {ann.r_min:.2f}, r_max {ann.r_max:.2f} px about the ring centre "
          f"(margin {ann.margin:g} px)")
    if new_cam is not None:
        print(f"  principal point  ({new_cam.cx:.2f}, {new_cam.cy:.2f}) px from {calib_path}: "
              f"{result['centre_offset_px']:.2f} px from the ring centre")
        print(f"  about it         r_min {new_cam.r_min:.2f}, r_max {new_cam.r_max:.2f} px")
    for f in written:
        print(f"  wrote {f}")
    return 0


def _annulus_yaml(calib_path: Path, camera) -> str:
    """The calibration with the new annulus: a project YAML keeps its other fields (comments are lost);
    any other format becomes the project's YAML."""
    import yaml

    from robot_driver.safe_yaml import load_yaml

    ann = {"r_min": round(float(camera.r_min), 3), "r_max": round(float(camera.r_max), 3)}
    if _calib_format(calib_path) == "project":
        d = load_yaml(calib_path)
        d["valid_annulus"] = ann
        return yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110)
    header = f"# From {calib_path.name} with the valid annulus of omniservo camera mask.\n"
    d = camera.to_dict()
    d["valid_annulus"] = ann
    return header + yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110)


# ------------------------------------------------------------------------------------------------ check
def _check(args: argparse.Namespace) -> int:
    return _run("check", _check_impl, args)


def _check_impl(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from robot_driver.clock import WALL
    from vision import sources as vs
    from vision.annulus import AnnulusError, find_annulus

    if args.seconds is not None and not (math.isfinite(args.seconds) and 0 < args.seconds <= 3600):
        raise InputError(f"--seconds {args.seconds}: expected 0 < S <= 3600")
    save = Path(args.save)
    if not save.parent.is_dir():
        raise InputError(f"--save {save}: the folder {save.parent} does not exist")
    camera = calib_path = None
    if args.calib is not None:
        calib_path, camera = _load_camera(args.calib)
    src = vs.open_source(args.source, timeout_s=2.0)
    live = isinstance(src, vs.DeviceSource)
    if live:
        stamp_kind = "arrival times"
    elif isinstance(src, vs.ImageFolderSource):
        named = all(p.stem.isdigit() and len(p.stem) >= 15 for p in src.files)
        stamp_kind = ("the file names (ns)" if named else
                      f"none: a nominal {src.fps:g} fps (the file names are not ns time stamps)")
    elif isinstance(src, vs.VideoFileSource):
        stamp_kind = "the video's time stamps"
    else:
        stamp_kind = "none (one picture)"
    limit = args.seconds if args.seconds is not None else (5.0 if live else None)
    props_start = src.properties() if live else None
    stamps: list[int] = []
    shapes: dict[tuple, int] = {}
    means: list[float] = []
    frame = None
    t0 = WALL.monotonic()
    try:
        while True:
            if live and limit is not None and WALL.monotonic() - t0 >= limit:
                break
            try:
                f = src.read()
            except vs.SourceStalled:
                if live:
                    continue
                raise
            if f is None:
                break
            if not live and limit is not None and stamps and (f.stamp_ns - stamps[0]) / 1e9 > limit:
                break
            stamps.append(int(f.stamp_ns))
            shapes[f.image.shape] = shapes.get(f.image.shape, 0) + 1
            g = f.image if f.image.ndim == 2 else cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
            means.append(float(g[::4, ::4].mean()))
            frame = f.image
            if live and len(stamps) % 30 == 0 and not args.json:
                _progress(f"  {len(stamps)} frames, {WALL.monotonic() - t0:.1f} s")
        props_end = src.properties() if live else None
        stats = src.stats.as_dict()
    finally:
        src.close()
    if frame is None:
        raise InputError(f"{args.source}: delivered no frame")
    st = np.asarray(stamps, np.int64)
    iv = np.diff(st) / 1e9 if len(st) > 1 else np.zeros(0)
    res: dict = {"source": str(args.source), "kind": "device" if live else "file/folder",
                 "frames": len(stamps), "seconds_read": WALL.monotonic() - t0,
                 "resolutions": [{"width": s[1], "height": s[0], "channels": s[2] if len(s) > 2 else 1,
                                  "frames": n} for s, n in shapes.items()]}
    if len(iv):
        med = float(np.median(iv))
        span = (st[-1] - st[0]) / 1e9
        gaps = iv > 1.5 * med if med > 0 else np.zeros(len(iv), bool)
        missing = int(np.sum(np.maximum(np.round(iv[gaps] / med) - 1, 0))) if med > 0 else 0
        res["timing"] = {
            "fps": (len(st) - 1) / span if span > 0 else None,
            "interval_median_ms": med * 1e3, "jitter_std_ms": float(np.std(iv)) * 1e3,
            "interval_p99_ms": float(np.percentile(iv, 99)) * 1e3, "interval_max_ms": float(iv.max()) * 1e3,
            "interval_min_ms": float(iv.min()) * 1e3, "gaps": int(gaps.sum()),
            "frames_missing_in_gaps": missing,
            "stamps": stamp_kind,
        }
    else:
        res["timing"] = None
    res["frames_repeated"] = stats["repeated"]
    res["frames_black"] = stats["black"]
    res["frames_dropped_by_reader"] = stats["dropped"]
    res["stalls"] = stats["stalls"]
    res["device"] = {"start": props_start, "end": props_end} if live else None
    gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    h, w = gray.shape
    warnings: list[str] = []
    if len(shapes) > 1:
        warnings.append(f"the frame size changed during the run: {len(shapes)} sizes")
    ann = None
    if camera is not None:
        if camera.width and camera.height and (camera.width, camera.height) != (w, h):
            warnings.append(f"frames are {w}x{h} px but the calibration {calib_path} is for "
                            f"{camera.width}x{camera.height}: the annulus and horizon are drawn as "
                            "calibrated")
        cx, cy, r_min, r_max = camera.cx, camera.cy, camera.r_min, camera.r_max
        res["annulus"] = {"from": str(calib_path), "cx": cx, "cy": cy, "r_min": r_min,
                          "r_max": r_max if math.isfinite(r_max) else None}
    else:
        try:
            ann = find_annulus(gray)
            cx, cy, r_min, r_max = ann.cx, ann.cy, ann.r_min, ann.r_max
            res["annulus"] = {"from": "found in the saved frame", "cx": cx, "cy": cy, "r_min": r_min,
                              "r_max": r_max}
        except AnnulusError as exc:
            cx = cy = r_min = r_max = None
            res["annulus"] = None
            warnings.append(f"no annulus found in the frame ({exc})")
    yy, xx = np.mgrid[0:h, 0:w]
    if cx is not None:
        rr = np.hypot(xx - cx, yy - cy)
        inside = (rr >= r_min) & ((rr <= r_max) if math.isfinite(r_max) else True)
    else:
        inside = np.ones((h, w), bool)
    vals = gray[inside]
    res["exposure_measured"] = {
        "mean_grey": float(vals.mean()), "saturated_share": float(np.mean(vals >= 250)),
        "dark_share": float(np.mean(vals <= 5)), "mean_grey_over_frames_std": float(np.std(means)),
        "where": "inside the annulus" if cx is not None else "the whole frame"}
    if res["exposure_measured"]["saturated_share"] > 0.05:
        warnings.append(f"{100 * res['exposure_measured']['saturated_share']:.0f} % of the annulus is "
                        "saturated: lower the exposure or gain")
    if res["frames_repeated"]:
        warnings.append(f"{res['frames_repeated']} frame(s) repeated byte for byte (a frozen camera or "
                        "driver)")
    if res["timing"] and res["timing"]["gaps"]:
        warnings.append(f"{res['timing']['gaps']} gap(s) in the stream (intervals over 1.5 x the median): "
                        f"about {res['timing']['frames_missing_in_gaps']} frame(s) missing")
    # the annotated frame
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    horizon_r = None
    if cx is not None:
        c16 = (int(round(cx * 16)), int(round(cy * 16)))
        for r in (r_min, r_max):
            if math.isfinite(r) and r > 0:
                cv2.circle(img, c16, int(round(r * 16)), (255, 160, 0), 1, cv2.LINE_AA, 4)
    if camera is not None:
        hp, hok = _horizon(camera)
        if hok.sum() > 2:
            cv2.polylines(img, [np.round(hp[hok]).astype(np.int32).reshape(-1, 1, 2)], True, (0, 255, 255), 1,
                          cv2.LINE_AA)
            horizon_r = _horizon_radius(camera)
    res["horizon_radius_px"] = horizon_r
    if camera is None:
        warnings.append("no --calib: the horizon is not drawn (it needs the calibration)")
    label = f"{w}x{h}"
    if res["timing"] and res["timing"]["fps"]:
        label += f"  {res['timing']['fps']:.1f} fps"
    label += "  blue: annulus" + ("  yellow: horizon" if horizon_r else "")
    cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(save), img):
        raise OSError(f"{save}: cannot write the picture")
    res["saved"] = str(save)
    res["warnings"] = warnings
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"camera check: {args.source} ({res['kind']}), {res['frames']} frames in "
          f"{res['seconds_read']:.1f} s")
    for r in res["resolutions"]:
        print(f"  resolution       {r['width']}x{r['height']}, {r['channels']} channel(s) "
              f"({r['frames']} frames)")
    t = res["timing"]
    if t:
        fps = "n/a" if t["fps"] is None else f"{t['fps']:.2f}"
        print(f"  frame rate       {fps} fps (stamps: {t['stamps']})")
        print(f"  interval         median {t['interval_median_ms']:.2f} ms, jitter (std) "
              f"{t['jitter_std_ms']:.2f} ms, p99 {t['interval_p99_ms']:.2f} ms, min "
              f"{t['interval_min_ms']:.2f} / max {t['interval_max_ms']:.2f} ms")
        print(f"  gaps             {t['gaps']} (about {t['frames_missing_in_gaps']} frames missing)")
    print(f"  repeated frames  {res['frames_repeated']}; black frames {res['frames_black']}; dropped by the "
          f"reader {res['frames_dropped_by_reader']}; stalls {res['stalls']}")
    if live:
        for key, label_ in (("exposure", "exposure"), ("auto_exposure", "auto exposure"), ("gain", "gain"),
                            ("fps", "nominal fps"), ("fourcc", "pixel format")):
            a_, b_ = (props_start or {}).get(key), (props_end or {}).get(key)
            shown = "not reported" if a_ is None and b_ is None else (
                f"{a_}" if a_ == b_ else f"{a_} -> {b_}")
            print(f"  {label_:<16} {shown}")
    else:
        print("  exposure, gain   not reported (not a device)")
    e = res["exposure_measured"]
    print(f"  brightness       mean grey {e['mean_grey']:.1f} ({e['where']}), "
          f"{100 * e['saturated_share']:.1f} % saturated, {100 * e['dark_share']:.1f} % black; "
          f"frame-to-frame std {e['mean_grey_over_frames_std']:.2f}")
    a = res["annulus"]
    if a:
        rmax = "inf" if a["r_max"] is None else f"{a['r_max']:.1f}"
        print(f"  annulus          centre ({a['cx']:.1f}, {a['cy']:.1f}), r {a['r_min']:.1f} .. {rmax} px "
              f"({a['from']})")
    if horizon_r:
        print(f"  horizon          radius {horizon_r:.1f} px")
    for w_ in warnings:
        print(f"  warning: {w_}")
    print(f"  saved {save}")
    return 0
