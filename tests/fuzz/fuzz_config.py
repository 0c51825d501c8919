"""Fuzz the configuration loaders: the one YAML loader (``robot_driver/safe_yaml.py``) and, on what it
returns, the parser of each kind of file (base, MAVLink base, controller, scenario, world, scene, fake
camera, stream and camera faults, launch file).

The input's first byte picks the kind, the rest is the file (seeded with the shipped ``config/``
files). It checks that only the documented errors escape (``yaml.YAMLError`` from the YAML loader, then
each parser's own error class), that every message of a file loaded from disk names that file, and
that what loads has finite numbers. Nothing is opened but the temporary file written here: no port, no
link, no process.

Run through ``tests/fuzz/run.py``, or ``python tests/fuzz/fuzz_config.py [CORPUS] -max_total_time=120``.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["robot_driver", "controller", "sim_hw", "omniservo.commands"]):
    import yaml

    from controller.config import ControllerConfigError, config_from_dict
    from omniservo.commands.run import LaunchError, load_launch
    from robot_driver.base import BaseError
    from robot_driver.mavlink import MavlinkBase
    from robot_driver.models import ConfigError, parse_base_config
    from robot_driver.safe_yaml import load_yaml
    from sim_hw.camera_faults import CameraFaultConfig
    from sim_hw.faults import FaultConfig
    from sim_hw.omnicam import CameraConfigError, MirrorCamera
    from sim_hw.scenario import ScenarioError, scenario_from_dict
    from sim_hw.scene import Scene, SceneConfigError
    from sim_hw.world import WorldConfig

ROOT = Path(__file__).resolve().parents[2]
WHERE = "fuzz.yaml"
TMP = Path(tempfile.mkdtemp(prefix="fuzz_config_"))


def finite(*values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def mavlink_base(doc):
    if isinstance(doc, dict) and isinstance(doc.get("signing"), dict):
        doc["signing"].pop("key_file", None)  # a key file is a path: read nothing but this input
    b = MavlinkBase.from_config(doc) if isinstance(doc, dict) else MavlinkBase.from_config({})
    assert b.limits is None or finite(b.limits.max_v, b.limits.max_w)


def base(doc):
    cfg = parse_base_config(doc, WHERE)
    assert finite(cfg.limits.max_v, cfg.limits.max_w, cfg.limits.max_acc_v, cfg.limits.max_acc_w)


def controller(doc):
    cfg = config_from_dict(doc if doc is not None else {}, where=WHERE)
    d = cfg.to_dict()
    d.pop("limits")
    assert all(isinstance(v, int) or math.isfinite(v) for k, v in d.items() if k != "mode"), d


def scenario(doc):
    sc = scenario_from_dict(doc, source=WHERE)
    assert finite(*sc.start) and 0 < sc.frame_rate <= 1000


def launch(doc):
    p = TMP / "launch.yaml"
    p.write_text(TEXT[0], encoding="utf-8", errors="surrogateescape")
    try:
        load_launch(p)
    except LaunchError as e:
        assert str(p) in str(e), e
        raise


#: kind → (parser of the parsed document, the errors it may raise)
KINDS = [
    (base, (ConfigError,)),
    (mavlink_base, (BaseError,)),
    (controller, (ControllerConfigError,)),
    (scenario, (ScenarioError,)),
    (lambda d: WorldConfig.from_dict(d, source=WHERE), (ValueError,)),
    (lambda d: Scene.from_config(d, source=WHERE, textures=False), (SceneConfigError,)),
    (lambda d: MirrorCamera.from_yaml(d if isinstance(d, dict) else {"model": d}), (CameraConfigError,)),
    (lambda d: FaultConfig.from_dict(d, source=WHERE), (ValueError,)),
    (lambda d: CameraFaultConfig.from_dict(d, source=WHERE), (ValueError,)),
    (launch, (LaunchError,)),
]
TEXT = [""]


def one_input(raw: bytes) -> None:
    if not raw:
        return
    parse, errors = KINDS[raw[0] % len(KINDS)]
    body = raw[1:]
    TEXT[0] = body.decode("utf-8", errors="surrogateescape")
    try:
        doc = load_yaml(WHERE, text=body)
    except yaml.YAMLError:
        return
    try:
        parse(doc)
    except errors as e:
        assert str(e), type(e)


def seeds() -> list[bytes]:
    """Starting inputs: each shipped configuration file, with the kind that reads it."""
    kinds = {"bases": [0, 1], "controller": [2], "scenarios": [3, 4, 5, 7, 8], "cameras": [6], "launch": [9]}
    out = []
    for folder, ks in kinds.items():
        for p in sorted((ROOT / "config" / folder).glob("*.yaml")):
            out += [bytes((k,)) + p.read_bytes() for k in ks]
    return out


if __name__ == "__main__":
    from _harness import main

    main(one_input, seeds)
