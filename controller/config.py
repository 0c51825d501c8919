"""Controller configuration: gains, thresholds and limits, loaded from ``config/controller/*.yaml``.

Every field is checked on load; a bad value raises :class:`ControllerConfigError` naming the file and
the field and what was expected. Angles in the file are in degrees (fields ending in ``_deg``); lengths
in m, arc lengths ``s`` in rad on the unit sphere, times in s, speeds in m/s and rad/s.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import yaml

from robot_driver.safe_yaml import load_yaml

MODES = ("paper", "robust")


class ControllerConfigError(ValueError):
    """A controller configuration is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class SpeedLimits:
    """Speed and acceleration limits (m/s, rad/s, m/s^2, rad/s^2), usually those of the base.

    ``v_quantum`` (m/s) and ``w_quantum`` (rad/s) are the base's command resolution: a command below one
    quantum is sent as zero (ARCOS VEL / RVEL are integers in mm/s and deg/s: 0.001 m/s, 0.01745 rad/s;
    MAVLink setpoints are floats: 0). The robust controller never asks a motion it needs below them.
    """

    max_v: float
    max_w: float
    max_acc_v: float = math.inf
    max_acc_w: float = math.inf
    v_quantum: float = 0.0
    w_quantum: float = 0.0


@dataclass(frozen=True)
class ControllerConfig:
    """All parameters of :class:`controller.servo.ServoController`.

    Paper gains (Sec. VI): k1 = 0.4, k2 = 3, beta/gamma = 17/19, d_hat0 = 4 m; switch threshold
    tau_v = 7 deg (Sec. VII).
    """

    mode: str = "robust"
    # --- step 1 (paper eqs. 11-17) ---
    k1: float = 0.4  #: 1/s
    k2: float = 3.0  #: 1/s (times rad^(1 - beta/gamma))
    beta: int = 17  #: odd positive integer, beta < gamma
    gamma: int = 19  #: odd positive integer
    d_hat0: float = 10.0  #: m, initial distance estimate, an upper bound of the room size (> d0)
    tau_v_deg: float = 7.0  #: step 1 -> step 2 switch when |y1|, |y2| below this
    # --- step 2 (paper eqs. 19-20) ---
    k_t: float = 10.0  #: m/s per rad of arc length s
    s_tol: float = 2.0e-4  #: rad, stop when s is below this
    # --- safety ---
    max_measurement_age: float = 0.5  #: s, older measurements give a zero command
    sin_min: float = 1.0e-6  #: |sin y1| floor in the paper law (no division by zero)
    #: s: the driver's obstacle guard stopped (or latched) for this long while a motion was asked → the
    #: run ends in phase "blocked" (zero, terminal like "done"); the guard freeing up before resumes it
    blocked_timeout: float = 15.0
    limits: SpeedLimits | None = None  #: None = no saturation (the paper's simulation)
    # --- paper mode: preliminary maneuver when y1 = 0 at the start (paper, remark to Prop. 1) ---
    prelim_min_deg: float = 1.0  #: rotate first when |y1| is below this
    prelim_rotation_deg: float = 30.0  #: the fixed rotation
    # --- robust mode ---
    rotate_target_deg: float = 45.0  #: alpha: rotation, then step 1, hold y1 at -sign(y2) * alpha
    rotate_tol_deg: float = 3.0
    sin_guard_deg: float = 5.0  #: back to the rotation if |y1| falls below this before y2 reaches 0
    k_rot: float = 2.0  #: 1/s, proportional gain of the rotations in place
    s_per_metre: float = 0.3  #: rad/m, upper bound of ds/dd in the scene (d >= s / s_per_metre)
    #: m, the least distance step 1's bounds assume while the vision says "good": |s| / s_per_metre bounds d
    #: only near the goal's axis (s measures the displacement along it and is 0 abeam of the goal), and a
    #: "good" measurement has a median parallax of min_parallax_deg (1 deg), which a baseline of a few cm
    #: does not give in a room
    good_min_distance: float = 0.05
    y2_step: float = 0.3  #: step 1 moves y2 by at most this fraction of itself per measurement period
    y2_tol_deg: float = 0.3  #: step 1 ends when |y2| is below this (then align in place)
    heading_tol_deg: float = 0.1  #: align ends when |y1 - y2| is below this
    k_heading: float = 3.0  #: 1/s, heading gain in step 2
    lateral_gain: float = 1.5  #: step 2 steers the heading to -lateral_gain * y2 (> 1 converges)
    lateral_max_deg: float = 8.0  #: bound of that heading offset
    lateral_smoothing: float = 0.15  #: weight of a new y2 in its exponential average (0-1] for steering
    steer_min_s: float = 0.002  #: rad, below this s the epipoles are not used for steering
    s_flip_margin: float = 3.0e-3  #: rad, s above its minimum by this (+ 30 %) = moving away
    max_flips: int = 2
    done_count: int = 3  #: consecutive measurements below tolerance needed to stop
    s_window: int = 5  #: step 2 decides on the trimmed mean of the last this many s
    max_refinements: int = 2  #: restarts from step 1 when step 2 ends above tolerance
    #: (0, 1]: the stopping bounds plan with a = stop_margin * limits.max_acc_v (m/s^2): step 1 slows so
    #: that braking at a moves y2 by less than the remaining |y2|, step 2 keeps |u1| <= sqrt(2 a d_low)
    #: with d_low = |s| / s_per_metre (a lower bound of d); the margin covers the law's own deceleration
    stop_margin: float = 0.5

    @property
    def power(self) -> float:
        return self.beta / self.gamma

    def with_limits(self, limits: SpeedLimits | None) -> ControllerConfig:
        return replace(self, limits=limits)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_POSITIVE = {
    "k1", "k2", "d_hat0", "tau_v_deg", "k_t", "s_tol", "max_measurement_age", "sin_min", "blocked_timeout",
    "prelim_min_deg", "prelim_rotation_deg", "rotate_target_deg", "rotate_tol_deg", "sin_guard_deg", "k_rot",
    "y2_tol_deg", "heading_tol_deg", "s_per_metre", "y2_step", "k_heading", "lateral_max_deg", "steer_min_s",
    "s_flip_margin",
}
_NONNEG = {"lateral_gain", "good_min_distance"}
_UNIT = {"lateral_smoothing", "stop_margin"}
_QUANTA = {"v_quantum", "w_quantum"}  #: limits fields that may be 0 (continuous command)
_INTS = {"beta", "gamma", "max_flips", "done_count", "max_refinements", "s_window"}


def _num(where: str, key: str, v: Any, positive: bool, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ControllerConfigError(f"{where}: field {key!r} must be a number, got {v!r}")
    try:
        f = float(v)
    except OverflowError:
        raise ControllerConfigError(
            f"{where}: field {key!r} must be finite, got an integer of {len(str(abs(v)))} digits"
        ) from None
    if math.isnan(f) or (math.isinf(f) and not allow_inf):
        raise ControllerConfigError(f"{where}: field {key!r} must be finite, got {v!r}")
    if positive and not f > 0:
        raise ControllerConfigError(f"{where}: field {key!r} must be > 0, got {v!r}")
    if not positive and f < 0:
        raise ControllerConfigError(f"{where}: field {key!r} must be >= 0, got {v!r}")
    return f


def _limits(where: str, v: Any) -> SpeedLimits | None:
    if v is None:
        return None
    if not isinstance(v, dict):
        raise ControllerConfigError(f"{where}: field 'limits' must be a mapping or null, got {v!r}")
    names = {f.name for f in fields(SpeedLimits)}
    unknown = set(v) - names
    if unknown:
        raise ControllerConfigError(
            f"{where}: unknown field(s) limits.{', limits.'.join(sorted(map(str, unknown)))} "
            f"(expected {', '.join(sorted(names))})"
        )
    for req in ("max_v", "max_w"):
        if req not in v:
            raise ControllerConfigError(f"{where}: field 'limits.{req}' is missing")
    vals = {
        k: _num(where, f"limits.{k}", v[k], positive=k not in _QUANTA, allow_inf=k not in _QUANTA) for k in v
    }
    return SpeedLimits(**vals)


def config_from_dict(data: dict[str, Any], where: str = "<dict>") -> ControllerConfig:
    """Build and validate a :class:`ControllerConfig` from a mapping (``where`` names its origin)."""
    if not isinstance(data, dict):
        raise ControllerConfigError(f"{where}: expected a mapping of fields, got {type(data).__name__}")
    names = {f.name for f in fields(ControllerConfig)}
    unknown = set(data) - names
    if unknown:
        raise ControllerConfigError(
            f"{where}: unknown field(s) {', '.join(sorted(map(str, unknown)))} "
            f"(known: {', '.join(sorted(names))})"
        )
    kw: dict[str, Any] = {}
    for key, v in data.items():
        if key == "mode":
            if v not in MODES:
                raise ControllerConfigError(f"{where}: field 'mode' must be one of {MODES}, got {v!r}")
            kw[key] = v
        elif key == "limits":
            kw[key] = _limits(where, v)
        elif key in _INTS:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ControllerConfigError(f"{where}: field {key!r} must be an integer, got {v!r}")
            if key in ("beta", "gamma") and (v <= 0 or v % 2 == 0):
                raise ControllerConfigError(f"{where}: field {key!r} must be a positive odd integer, got {v}")
            if v < 0:
                raise ControllerConfigError(f"{where}: field {key!r} must be >= 0, got {v}")
            kw[key] = v
        elif key in _UNIT:
            kw[key] = _num(where, key, v, positive=True)
            if kw[key] > 1.0:
                raise ControllerConfigError(f"{where}: field {key!r} must be in (0, 1], got {v!r}")
        else:
            kw[key] = _num(where, key, v, positive=key in _POSITIVE)
            if key not in _POSITIVE and key not in _NONNEG:  # pragma: no cover - table completeness
                raise ControllerConfigError(f"{where}: field {key!r} has no validation rule")
    cfg = ControllerConfig(**kw)
    if not cfg.beta < cfg.gamma:
        raise ControllerConfigError(
            f"{where}: fields 'beta' < 'gamma' required (odd-root power beta/gamma < 1), "
            f"got {cfg.beta}/{cfg.gamma}"
        )
    if cfg.done_count < 1:
        raise ControllerConfigError(f"{where}: field 'done_count' must be >= 1, got {cfg.done_count}")
    if cfg.s_window < 1:
        raise ControllerConfigError(f"{where}: field 's_window' must be >= 1, got {cfg.s_window}")
    return cfg


def _resolve(name: str | os.PathLike[str]) -> Path:
    """A name in ``$OMNISERVO_CONFIG/controller`` or ``config/controller`` of the source tree."""
    env = os.environ.get("OMNISERVO_CONFIG")
    folder = (Path(env) if env else Path(__file__).resolve().parent.parent / "config") / "controller"
    n = Path(name).name
    for c in (folder / n, folder / f"{n}.yaml", folder / f"{n}.yml"):
        if c.is_file():
            return c
    raise FileNotFoundError(f"no controller configuration {str(name)!r}: not a file, and not in {folder}")


def limits_from_base(path_or_name: str | os.PathLike[str]) -> SpeedLimits:
    """The ``limits`` section (max_v, max_w, max_acc_v, max_acc_w, and the command resolution v_quantum,
    w_quantum when given; SI) of a base configuration file (``config/bases/<name>.yaml`` or a path)."""
    p = Path(path_or_name)
    if not p.is_file():
        env = os.environ.get("OMNISERVO_CONFIG")
        folder = (Path(env) if env else Path(__file__).resolve().parent.parent / "config") / "bases"
        cands = [folder / p.name, folder / f"{p.name}.yaml"]
        found = [c for c in cands if c.is_file()]
        if not found:
            raise FileNotFoundError(
                f"no base configuration {str(path_or_name)!r}: not a file, and not in {folder}"
            )
        p = found[0]
    try:
        data = load_yaml(p)
    except yaml.YAMLError as exc:
        raise ControllerConfigError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or "limits" not in data:
        raise ControllerConfigError(f"{p}: field 'limits' is missing (a base configuration has one)")
    lim = _limits(str(p), data["limits"])
    if lim is None:
        raise ControllerConfigError(f"{p}: field 'limits' must be a mapping, got null")
    return lim


def load_controller_config(
    path_or_dict: str | os.PathLike[str] | dict[str, Any], limits: SpeedLimits | None = None
) -> ControllerConfig:
    """Load a controller configuration from a YAML file, a name in ``config/controller/``, or a dict.

    ``limits``, if given, replaces the file's limits (typically the base's own limits).
    """
    if isinstance(path_or_dict, dict):
        cfg = config_from_dict(path_or_dict)
    else:
        p = Path(path_or_dict)
        if not p.is_file():
            p = _resolve(path_or_dict)
        try:
            data = load_yaml(p)
        except (yaml.YAMLError, ValueError) as exc:  # ValueError: not UTF-8, or an integer of > 4300 digits
            raise ControllerConfigError(f"{p}: not valid YAML: {exc}") from exc
        cfg = config_from_dict(data if data is not None else {}, where=str(p))
    return cfg.with_limits(limits) if limits is not None else cfg
