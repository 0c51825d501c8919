"""Base configuration files (``config/bases/*.yaml``): protocol, model parameters, limits.

Every file has ``protocol:`` (``arcos`` or ``mavlink``) and a ``limits:`` block in SI units
(``max_v`` m/s, ``max_w`` rad/s, ``max_acc_v`` m/s², ``max_acc_w`` rad/s², and optionally the command
resolution ``v_quantum`` m/s and ``w_quantum`` rad/s, 0 when absent: ARCOS VEL/RVEL are integers in mm/s
and deg/s, so 0.001 and 0.017453; MAVLink setpoints are floats, 0). ARCOS files also carry the
ARIA conversion factors (protocol units: mm per encoder unit, rad per angle unit, ...), the firmware's
absolute caps and link timing; see ``config/bases/pioneer3dx.yaml``. Other protocols' own fields are
kept in :attr:`BaseConfig.raw` for their module to read.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot_driver.base import Limits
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
    return BaseConfig(path=path, name=path.stem, protocol=protocol, model=model, limits=limits,
                      arcos=arcos, raw=dict(doc), v_quantum=v_quantum, w_quantum=w_quantum)
