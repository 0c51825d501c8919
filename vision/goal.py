"""The goal folder: the goal image saved together with the calibration and mounting it was taken with.

Layout of a goal folder::

    goal/
      goal.yaml     # what this is: format, stamp_ns, source, file names, the pose if known (sim)
      image.png     # the goal image, lossless, as captured
      camera.yaml   # the camera calibration and mounting (the project's camera YAML)

The paper's "desired image previously acquired": the servo drives the robot back to where ``image.png``
was taken. The calibration travels with the image, so a goal taken with one camera is never used with
another camera's calibration by mistake.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "omniservo-goal/1"
GOAL_FILE = "goal.yaml"
IMAGE_FILE = "image.png"
CAMERA_FILE = "camera.yaml"


class GoalError(ValueError):
    """A goal folder is missing, incomplete or inconsistent; the message names the file and the field."""


@dataclass
class GoalRecord:
    """A loaded goal: ``image`` (uint8, as saved), ``camera`` (:class:`vision.camera.UnifiedCamera`),
    ``stamp_ns`` (capture time), ``source`` (where it came from), ``pose`` ((x, y, θ) m, m, rad in the
    world frame when known, e.g. rendered by the simulator; else None), ``folder``."""

    image: np.ndarray
    camera: object
    stamp_ns: int
    source: str
    pose: tuple[float, float, float] | None
    folder: Path


def save_goal(folder: str | os.PathLike[str], image: np.ndarray, camera, *, stamp_ns: int | None = None,
              source: str = "", pose: tuple[float, float, float] | None = None,
              overwrite: bool = False) -> Path:
    """Write a goal folder (see the module docstring); returns its path. Refuses to overwrite an existing
    goal unless ``overwrite``. The image must have the calibration's size."""
    import cv2
    import yaml

    from vision.camera import save_calibration

    folder = Path(folder)
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise GoalError(f"{folder}: the goal image must be a uint8 H x W (x C) array")
    h, w = image.shape[:2]
    if int(camera.width) and int(camera.height) and (w, h) != (int(camera.width), int(camera.height)):
        raise GoalError(f"{folder}: goal image is {w}x{h} but the calibration is "
                        f"{int(camera.width)}x{int(camera.height)}")
    if (folder / GOAL_FILE).exists() and not overwrite:
        raise GoalError(f"{folder}: a goal is already saved there (remove it or pass overwrite)")
    folder.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(folder / IMAGE_FILE), image):
        raise GoalError(f"{folder / IMAGE_FILE}: cannot write the image")
    save_calibration(camera, folder / CAMERA_FILE)
    meta = {
        "format": FORMAT,
        "stamp_ns": int(time.time_ns() if stamp_ns is None else stamp_ns),
        "source": str(source),
        "image": IMAGE_FILE,
        "camera": CAMERA_FILE,
        "width": int(w),
        "height": int(h),
    }
    if pose is not None:
        meta["pose"] = {"x": float(pose[0]), "y": float(pose[1]), "theta": float(pose[2])}
    (folder / GOAL_FILE).write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return folder


MAX_PIXELS = 1 << 26  #: the largest goal image decoded when the calibration gives no size (64 Mpx)


def _check_png_size(img_path: Path, camera) -> None:
    """Refuse a PNG whose header promises another size than the calibration's (or more than
    :data:`MAX_PIXELS`) before decoding it: a small compressed file can expand to gigabytes."""
    with open(img_path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return  # not a PNG: the decoder decides
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    cw, ch = int(camera.width), int(camera.height)
    if cw and ch and (w, h) != (cw, ch):
        raise GoalError(f"{img_path}: image is {w}x{h} but the calibration is {cw}x{ch}")
    if w * h > MAX_PIXELS:
        raise GoalError(f"{img_path}: image header says {w}x{h} pixels, more than {MAX_PIXELS}")


def load_goal(folder: str | os.PathLike[str]) -> GoalRecord:
    """Read a goal folder; :class:`GoalError` naming the file and field for anything missing or wrong."""
    import cv2
    import yaml

    from robot_driver.safe_yaml import load_yaml
    from vision.camera import CalibrationError, load_calibration

    folder = Path(folder)
    if not folder.exists():
        raise GoalError(f"{folder}: no such goal folder")
    if not folder.is_dir():
        raise GoalError(f"{folder}: a goal is a folder (with {GOAL_FILE}, {IMAGE_FILE}, {CAMERA_FILE}), "
                        "not a file")
    meta_path = folder / GOAL_FILE
    if not meta_path.is_file():
        raise GoalError(f"{meta_path}: missing (not a goal folder? create one with 'omniservo goal capture')")
    try:
        meta = load_yaml(meta_path)
    except (OSError, yaml.YAMLError, ValueError) as exc:  # ValueError: not UTF-8
        raise GoalError(f"{meta_path}: not readable YAML: {exc}") from exc
    if not isinstance(meta, dict):
        raise GoalError(f"{meta_path}: expected a mapping")
    if meta.get("format") != FORMAT:
        raise GoalError(f"{meta_path}: field 'format': expected {FORMAT!r}, got {meta.get('format')!r}")
    for key, default in (("image", IMAGE_FILE), ("camera", CAMERA_FILE)):
        name = meta.get(key, default)
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise GoalError(f"{meta_path}: field {key!r}: expected a file name inside the goal folder, "
                            f"got {name!r}")
    img_path = folder / meta.get("image", IMAGE_FILE)
    cam_path = folder / meta.get("camera", CAMERA_FILE)
    if not img_path.is_file():
        raise GoalError(f"{img_path}: missing goal image")
    try:
        camera = load_calibration(cam_path)
    except CalibrationError as exc:
        raise GoalError(str(exc)) from exc
    _check_png_size(img_path, camera)
    image = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint8:
        raise GoalError(f"{img_path}: not a readable 8-bit image")
    h, w = image.shape[:2]
    if int(camera.width) and int(camera.height) and (w, h) != (int(camera.width), int(camera.height)):
        raise GoalError(f"{img_path}: image is {w}x{h} but {cam_path.name} is "
                        f"{int(camera.width)}x{int(camera.height)}")
    stamp = meta.get("stamp_ns")
    if not isinstance(stamp, int) or isinstance(stamp, bool):
        raise GoalError(f"{meta_path}: field 'stamp_ns': expected an integer (ns since the Unix epoch), "
                        f"got {stamp!r}")
    pose = None
    if meta.get("pose") is not None:
        p = meta["pose"]
        try:
            pose = (float(p["x"]), float(p["y"]), float(p["theta"]))
        except (TypeError, KeyError, ValueError, OverflowError) as exc:
            raise GoalError(f"{meta_path}: field 'pose': expected x, y, theta numbers, got {p!r}") from exc
        if not all(math.isfinite(v) for v in pose):
            raise GoalError(f"{meta_path}: field 'pose': non-finite value in {pose}")
    return GoalRecord(image=image, camera=camera, stamp_ns=stamp, source=str(meta.get("source", "")),
                      pose=pose, folder=folder)
