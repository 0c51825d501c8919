"""Base configuration files (``config/bases/*.yaml``): protocol, model parameters, limits.

Every file has ``protocol:`` (``arcos`` or ``mavlink``) and a ``limits:`` block in SI units
(``max_v`` m/s, ``max_w`` rad/s, ``max_acc_v`` m/s², ``max_acc_w`` rad/s², and optionally the command
resolution ``v_quantum`` m/s and ``w_quantum`` rad/s, 0 when absent: ARCOS VEL/RVEL are integers in mm/s
and deg/s, so 0.001 and 0.017453; MAVLink setpoints are floats, 0). ARCOS files also carry the
ARIA conversion factors (protocol units: mm per encoder unit, rad per angle unit, ...), the firmware's
absolute caps and link timing; see ``config/bases/pioneer3dx.yaml``. Other protocols' own fields are
kept in :attr:`BaseConfig.raw` for their module to read.

The obstacle guard (:mod:`robot_driver.collision`) reads three more blocks, in SI units (m, deg in the
names that say so): ``footprint`` (``front``, ``rear``, ``width``: ARIA's RobotLengthFront,
RobotLengthRear, RobotWidth), ``sensors`` (ARCOS: ``sonar`` with ``count``, ``beam_width_deg``,
``min_range``, ``max_range`` and ``units`` — one ``[index, x, y, heading_deg]`` per sonar, ARIA's
SonarUnit lines in m; ``bumpers: {front: N, rear: N}`` bits; ``ledge_ir: true|false``. MAVLink:
``rangefinders`` — ``{id, x, y, heading_deg, beam_width_deg}`` per DISTANCE_SENSOR id — and
``obstacle_distance: {x, y, from_deg, to_deg}``, the sectors of OBSTACLE_DISTANCE the guard needs), and
``guard`` (:class:`robot_driver.collision.GuardConfig` fields plus ``enabled``). The guard is on whenever
the base has sensors; a file with ``guard: {enabled: false}`` switches it off (the driver warns). A
base with the guard on and no sensor geometry, or an inconsistent one (a count that does not match the
units, a repeated index, a sonar far outside the footprint, min_range >= max_range), is refused with the
file and the field.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot_driver.base import Limits
from robot_driver.collision import Footprint, GuardConfig, GuardConfigError, SensorSpec
from robot_driver.config_paths import resolve_config
from robot_driver.safe_yaml import load_yaml

PROTOCOLS = ("arcos", "mavlink")


class ConfigError(ValueError):
    """A base configuration file is missing a field or has a bad value; the message names both."""


@dataclass(frozen=True)
class ArcosParams:
    """ARCOS model parameters (ARIA ``params/<subclass>.p``)."""

    subclass: str
    robot_class: str = "Pioneer"
    baud: int = 9600
    velocity_command: str = "vel_rvel"  #: "vel_rvel" or "vel2"
    dist_conv_factor: float = 0.485  #: mm per XPOS/YPOS unit
    vel_conv_factor: float = 1.0  #: mm/s per wheel velocity unit
    angle_conv_factor: float = 2 * math.pi / 4096  #: rad per THPOS unit
    range_conv_factor: float = 1.0  #: mm per sonar unit
    diff_conv_factor: float = 0.0056  #: rad/s = (right - left) mm/s / 2 * this
    vel2_divisor: int = 20  #: mm/s per VEL2 unit
    absolute_max_v: float = 2.2  #: m/s
    absolute_max_w: float = math.radians(500)  #: rad/s
    keepalive: float = 0.5  #: s
    sip_timeout: float = 0.6  #: s
    set_firmware_limits: bool = True
    switch_to_baud: int = 38400  #: HOSTBAUD to this after CONFIG says AUTOBAUD 2 (serial only; 0 = never)


@dataclass(frozen=True)
class BaseConfig:
    """A loaded base configuration."""

    path: Path
    name: str  #: file stem, e.g. "pioneer3dx"
    protocol: str
    model: str  #: human-readable model name
    limits: Limits
    arcos: ArcosParams | None = None
    raw: dict[str, Any] = field(default_factory=dict)
    v_quantum: float = 0.0  #: m/s, forward-speed command resolution (0 = continuous)
    w_quantum: float = 0.0  #: rad/s, yaw-rate command resolution (0 = continuous)
    sensors: BaseSensors | None = None  #: the guard's footprint, sensors and zones (None: no sensors)


@dataclass(frozen=True)
class BaseSensors:
    """What the obstacle guard knows of a base: footprint, range sensors (body frame), bumpers, zones.

    ``sonar_index`` maps an ARCOS SIP sonar number to its position in ``specs``; ``rangefinder_index``
    a MAVLink DISTANCE_SENSOR id to its position; ``sector_range`` the (first, count, from_deg, to_deg)
    of the OBSTACLE_DISTANCE sectors in ``specs`` (5° each, 0° ahead, counter-clockwise here).
    """

    footprint: Footprint
    specs: tuple[SensorSpec, ...]
    guard: GuardConfig
    enabled: bool = True
    sonar_index: dict[int, int] = field(default_factory=dict)
    rangefinder_index: dict[int, int] = field(default_factory=dict)
    sector_range: tuple[int, int, float, float] | None = None
    bumpers_front: int = 0  #: number of front bumper bits
    bumpers_rear: int = 0
    ledge_ir: bool = False


def _get(d: dict, key: str, where: str, kind: type, default: Any = ...) -> Any:
    if key not in d or d[key] is None:
        if default is ...:
            raise ConfigError(f"{where}: missing field {key!r}")
        return default
    v = d[key]
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, int | float) or abs(v) > 1e300 or not math.isfinite(v):
            big = isinstance(v, int) and not isinstance(v, bool) and abs(v) > 1e300
            shown = f"an integer of {len(str(abs(v)))} digits" if big else repr(v)
            raise ConfigError(f"{where}: field {key!r} must be a finite number, got {shown}")
        return float(v)
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{where}: field {key!r} must be an integer, got {v!r}")
        return v
    if kind is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: field {key!r} must be true or false, got {v!r}")
        return v
    if not isinstance(v, kind):
        raise ConfigError(f"{where}: field {key!r} must be a {kind.__name__}, got {v!r}")
    return v


def parse_limits(d: Any, where: str) -> Limits:
    """A :class:`Limits` from a ``limits:`` mapping; every value must be finite and > 0."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: 'limits' must be a mapping with max_v, max_w, max_acc_v, max_acc_w")
    vals = {}
    for k in ("max_v", "max_w", "max_acc_v", "max_acc_w"):
        v = _get(d, k, f"{where}: limits", float)
        if v <= 0:
            raise ConfigError(f"{where}: limits.{k} must be > 0, got {v}")
        vals[k] = v
    return Limits(**vals)


def parse_quanta(d: Any, where: str) -> tuple[float, float]:
    """``(v_quantum m/s, w_quantum rad/s)`` from a ``limits:`` mapping; absent = 0, else finite and >= 0."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: 'limits' must be a mapping with max_v, max_w, max_acc_v, max_acc_w")
    out = []
    for k in ("v_quantum", "w_quantum"):
        v = _get(d, k, f"{where}: limits", float, 0.0)
        if v < 0:
            raise ConfigError(f"{where}: limits.{k} must be >= 0 (0 = continuous), got {v}")
        out.append(v)
    return out[0], out[1]


def load_base_config(name_or_path: str | os.PathLike[str]) -> BaseConfig:
    """Load a base configuration by file path or by name in ``config/bases/``.

    Raises :class:`FileNotFoundError` (unknown name) or :class:`ConfigError` naming the file and field.
    """
    path = resolve_config(name_or_path, "bases")
    try:
        doc = load_yaml(path)
    except (yaml.YAMLError, ValueError) as e:  # ValueError: not UTF-8, or an integer of > 4300 digits
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    return parse_base_config(doc, path)


def parse_base_config(doc: Any, path: Path | str = "<config>") -> BaseConfig:
    """A :class:`BaseConfig` from an already-parsed YAML document."""
    path = Path(path)
    where = str(path)
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    protocol = _get(doc, "protocol", where, str)
    if protocol not in PROTOCOLS:
        raise ConfigError(f"{where}: protocol {protocol!r} unknown, expected one of {', '.join(PROTOCOLS)}")
    limits = parse_limits(doc.get("limits"), where)
    v_quantum, w_quantum = parse_quanta(doc.get("limits"), where)
    model = str(doc.get("model", path.stem))
    arcos = None
    if protocol == "arcos":
        conv = doc.get("conversion") or {}
        absmax = doc.get("absolute_max") or {}
        link = doc.get("link") or {}
        for name, block in (("conversion", conv), ("absolute_max", absmax), ("link", link)):
            if not isinstance(block, dict):
                raise ConfigError(f"{where}: {name!r} must be a mapping")
        cw = f"{where}: conversion"
        vc = _get(doc, "velocity_command", where, str, "vel_rvel")
        if vc not in ("vel_rvel", "vel2"):
            raise ConfigError(f"{where}: velocity_command {vc!r}, expected 'vel_rvel' or 'vel2'")
        arcos = ArcosParams(
            subclass=_get(doc, "subclass", where, str),
            robot_class=_get(doc, "class", where, str, "Pioneer"),
            baud=_get(doc, "baud", where, int, 9600),
            velocity_command=vc,
            dist_conv_factor=_get(conv, "dist_conv_factor", cw, float),
            vel_conv_factor=_get(conv, "vel_conv_factor", cw, float, 1.0),
            angle_conv_factor=_get(conv, "angle_conv_factor", cw, float, 2 * math.pi / 4096),
            range_conv_factor=_get(conv, "range_conv_factor", cw, float, 1.0),
            diff_conv_factor=_get(conv, "diff_conv_factor", cw, float, 0.0056),
            vel2_divisor=_get(conv, "vel2_divisor", cw, int, 20),
            absolute_max_v=_get(absmax, "v", f"{where}: absolute_max", float, 2.2),
            absolute_max_w=_get(absmax, "w", f"{where}: absolute_max", float, math.radians(500)),
            keepalive=_get(link, "keepalive", f"{where}: link", float, 0.5),
            sip_timeout=_get(link, "sip_timeout", f"{where}: link", float, 0.6),
            set_firmware_limits=_get(link, "set_firmware_limits", f"{where}: link", bool, True),
            switch_to_baud=_get(link, "switch_to_baud", f"{where}: link", int, 38400),
        )
        if arcos.switch_to_baud not in (0, 9600, 19200, 38400, 57600, 115200):
            raise ConfigError(f"{where}: link.switch_to_baud {arcos.switch_to_baud}: expected 0 (never) or "
                              f"9600, 19200, 38400, 57600, 115200")
        for k in ("dist_conv_factor", "vel_conv_factor", "angle_conv_factor", "diff_conv_factor"):
            if getattr(arcos, k) <= 0:
                raise ConfigError(f"{where}: conversion.{k} must be > 0")
        if arcos.vel2_divisor <= 0:
            raise ConfigError(f"{where}: conversion.vel2_divisor must be > 0")
        if not 0 < arcos.keepalive <= 1.5:
            raise ConfigError(f"{where}: link.keepalive must be in (0, 1.5] s (the firmware watchdog is 2 s)")
        if arcos.sip_timeout <= 0:
            raise ConfigError(f"{where}: link.sip_timeout must be > 0")
        if limits.max_v > arcos.absolute_max_v or limits.max_w > arcos.absolute_max_w:
            raise ConfigError(
                f"{where}: limits (max_v {limits.max_v}, max_w {limits.max_w}) exceed absolute_max "
                f"(v {arcos.absolute_max_v}, w {arcos.absolute_max_w})"
            )
    sensors = parse_sensors(doc, where, protocol, limits)
    return BaseConfig(path=path, name=path.stem, protocol=protocol, model=model, limits=limits,
                      arcos=arcos, raw=dict(doc), v_quantum=v_quantum, w_quantum=w_quantum, sensors=sensors)


_GUARD_FLOATS = ("stop_margin", "stop_hysteresis", "side_margin", "slow_margin", "slow_factor",
                 "approach_time", "deceleration", "rotation_margin", "rotation_deceleration",
                 "sensor_timeout", "range_tolerance", "horizon")
OBSTACLE_SECTORS = 72  #: OBSTACLE_DISTANCE sectors (5° each)


def _block(d: Any, name: str, where: str) -> dict:
    v = d.get(name) if isinstance(d, dict) else None
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: {name!r} must be a mapping")
    return v


def parse_sensors(doc: dict, where: str, protocol: str, limits: Limits) -> BaseSensors | None:
    """The ``footprint`` / ``sensors`` / ``guard`` blocks (see the module docstring), or None when the
    file has none of them."""
    if not any(k in doc for k in ("footprint", "sensors", "guard")):
        return None
    guard_d = _block(doc, "guard", where)
    sens_d = _block(doc, "sensors", where)
    enabled = _get(guard_d, "enabled", f"{where}: guard", bool, True)
    gw = f"{where}: guard"
    kw: dict[str, Any] = {k: _get(guard_d, k, gw, float) for k in _GUARD_FLOATS if k in guard_d}
    kw.setdefault("deceleration", limits.max_acc_v)
    kw.setdefault("rotation_deceleration", limits.max_acc_w)
    if "beam_samples" in guard_d:
        kw["beam_samples"] = _get(guard_d, "beam_samples", gw, int)
    if "latch_bumpers" in guard_d:
        kw["latch_bumpers"] = _get(guard_d, "latch_bumpers", gw, bool)
    unknown = sorted(set(guard_d) - set(_GUARD_FLOATS) - {"enabled", "beam_samples", "latch_bumpers"})
    if unknown:
        raise ConfigError(f"{gw}: unknown field(s) {', '.join(map(str, unknown))}")
    try:
        guard = GuardConfig(**kw)
    except GuardConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    fw = f"{where}: footprint"
    fp_d = _block(doc, "footprint", where)
    if not fp_d:
        if not enabled:
            return BaseSensors(Footprint(0.2, 0.2, 0.2), (), guard, enabled=False)
        raise ConfigError(f"{where}: missing field 'footprint' (front, rear, width in m) for the obstacle "
                          f"guard (or set guard.enabled: false)")
    front, rear, width = (_get(fp_d, k, fw, float) for k in ("front", "rear", "width"))
    for k, v in (("front", front), ("rear", rear), ("width", width)):
        if not 0.05 <= v <= 5.0:
            raise ConfigError(f"{fw}.{k} must be in [0.05, 5] m, got {v}")
    fp = Footprint(front, rear, width / 2.0)
    specs: list[SensorSpec] = []
    sonar_index: dict[int, int] = {}
    rf_index: dict[int, int] = {}
    sector_range = None

    def place(x: float, y: float, field_name: str) -> None:
        if not (-fp.rear - 0.2 <= x <= fp.front + 0.2 and abs(y) <= fp.half_width + 0.2):
            raise ConfigError(f"{field_name}: position ({x}, {y}) m is more than 0.2 m outside the footprint "
                              f"(front {fp.front}, rear {fp.rear}, half width {fp.half_width} m): mm instead "
                              f"of m?")

    def ranges(d: dict, w: str, dmin: float, dmax: float) -> tuple[float, float]:
        lo = _get(d, "min_range", w, float, dmin)
        hi = _get(d, "max_range", w, float, dmax)
        if not 0 <= lo < hi <= 100:
            raise ConfigError(f"{w}: min_range {lo} and max_range {hi} must satisfy 0 <= min < max <= 100 m")
        return lo, hi

    def beam(d: dict, w: str, default: float) -> float:
        b = _get(d, "beam_width_deg", w, float, default)
        if not 0 < b <= 180:
            raise ConfigError(f"{w}.beam_width_deg must be in (0, 180], got {b}")
        return math.radians(b)

    sonar = _block(sens_d, "sonar", f"{where}: sensors")
    if sonar:
        sw = f"{where}: sensors.sonar"
        count = _get(sonar, "count", sw, int)
        units = sonar.get("units")
        if not isinstance(units, list):
            raise ConfigError(f"{sw}: missing field 'units' (a list of [index, x m, y m, heading_deg])")
        if len(units) != count:
            raise ConfigError(f"{sw}: count is {count} but {len(units)} units are listed")
        fov = beam(sonar, sw, 30.0)
        lo, hi = ranges(sonar, sw, 0.1, 5.0)
        for k, u in enumerate(units):
            uw = f"{sw}.units[{k}]"
            if (not isinstance(u, list) or len(u) != 4 or any(isinstance(e, bool) for e in u)
                    or not isinstance(u[0], int) or not all(isinstance(e, int | float) for e in u[1:])
                    or not all(abs(e) < 1e6 for e in u if not (isinstance(e, float) and math.isnan(e)))):
                raise ConfigError(f"{uw}: expected [index, x m, y m, heading_deg], got {u!r}"[:200])
            idx, x, y, h = u[0], float(u[1]), float(u[2]), float(u[3])
            if not all(math.isfinite(v) for v in (x, y, h)) or abs(h) > 360:
                raise ConfigError(f"{uw}: x, y must be finite and heading_deg in [-360, 360], got {u!r}")
            if not 0 <= idx <= 31:
                raise ConfigError(f"{uw}: sonar index {idx} out of 0..31 (a SIP sonar number)")
            if idx in sonar_index:
                raise ConfigError(f"{uw}: sonar index {idx} listed twice")
            place(x, y, uw)
            sonar_index[idx] = len(specs)
            specs.append(SensorSpec(f"sonar{idx}", x, y, math.radians(h), fov, lo, hi))
    rfs = sens_d.get("rangefinders") if isinstance(sens_d, dict) else None
    if rfs is not None:
        rw = f"{where}: sensors.rangefinders"
        if not isinstance(rfs, list):
            raise ConfigError(f"{rw}: expected a list of {{id, x, y, heading_deg, beam_width_deg}}")
        for k, r in enumerate(rfs):
            w = f"{rw}[{k}]"
            if not isinstance(r, dict):
                raise ConfigError(f"{w}: expected a mapping {{id, x, y, heading_deg, beam_width_deg}}")
            rid = _get(r, "id", w, int)
            if not 0 <= rid <= 255 or rid in rf_index:
                raise ConfigError(f"{w}.id {rid}: must be 0..255 and not repeated")
            x, y, h = (_get(r, k2, w, float, 0.0) for k2 in ("x", "y", "heading_deg"))
            place(x, y, w)
            lo, hi = ranges(r, w, 0.05, 10.0)
            rf_index[rid] = len(specs)
            specs.append(SensorSpec(f"rangefinder{rid}", x, y, math.radians(h), beam(r, w, 20.0), lo, hi))
    od = _block(sens_d, "obstacle_distance", f"{where}: sensors")
    if od:
        ow = f"{where}: sensors.obstacle_distance"
        x, y = _get(od, "x", ow, float, 0.0), _get(od, "y", ow, float, 0.0)
        place(x, y, ow)
        a0, a1 = _get(od, "from_deg", ow, float, -180.0), _get(od, "to_deg", ow, float, 180.0)
        if not -180 <= a0 < a1 <= 180:
            raise ConfigError(f"{ow}: from_deg {a0} and to_deg {a1} must satisfy -180 <= from < to <= 180")
        lo, hi = ranges(od, ow, 0.05, 10.0)
        first = len(specs)
        for i in range(OBSTACLE_SECTORS):
            ang = i * 5.0 if i * 5.0 <= 180 else i * 5.0 - 360.0  # sector i: i*5° clockwise (FRD)
            ccw = -ang
            if a0 <= ccw <= a1:
                specs.append(SensorSpec(f"sector{i}", x, y, math.radians(ccw), math.radians(5.0), lo, hi))
        sector_range = (first, len(specs) - first, a0, a1)
    bumps = _block(sens_d, "bumpers", f"{where}: sensors")
    bf = _get(bumps, "front", f"{where}: sensors.bumpers", int, 0)
    br = _get(bumps, "rear", f"{where}: sensors.bumpers", int, 0)
    if not (0 <= bf <= 7 and 0 <= br <= 7):
        raise ConfigError(f"{where}: sensors.bumpers front/rear must be 0..7 bits, got {bf}, {br}")
    ledge = _get(sens_d, "ledge_ir", f"{where}: sensors", bool, False) if isinstance(sens_d, dict) else False
    if enabled:
        if protocol == "arcos" and not sonar:
            raise ConfigError(f"{where}: missing field 'sensors.sonar' (the sonar geometry) for the obstacle "
                              f"guard (or set guard.enabled: false)")
        if not specs and not (bf or br):
            raise ConfigError(f"{where}: missing field 'sensors' (sonar, rangefinders or obstacle_distance) "
                              f"for the obstacle guard (or set guard.enabled: false)")
    return BaseSensors(fp, tuple(specs), guard, enabled, sonar_index, rf_index, sector_range, bf, br, ledge)
