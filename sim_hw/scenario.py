"""Scenarios for software-in-the-loop runs: where the robot starts, the goal, the room, the camera,
the base and the world's parameters (``config/scenarios/<name>.yaml``).

Frames and units: poses ``(x, y, θ)`` in the paper's world frame (the goal robot frame; m, m, rad);
the goal is always ``(0, 0, π/2)``. Angles in the YAML may be numbers (rad) or the strings ``pi/2``,
``-pi/4``, ``3*pi/4``; lengths may be ``sqrt(2)``-style expressions of numbers, ``pi`` and ``sqrt``.

File layout::

    name: paper_section6
    description: ...
    start: [sqrt(2), sqrt(2), pi/2]      # m, m, rad
    goal: [0, 0, pi/2]                   # optional; must be (0, 0, pi/2)
    camera: sim_paraboloid_640           # a name in config/cameras/ or a path
    base: p3dx                           # the fake base's model
    frame_rate: 15.0                     # Hz, the fake camera's rate
    world: {wheel_base: 0.357, ...}      # sim_hw.world.WorldConfig fields (start_pose is set from start)
    scene: {...}                         # sim_hw.scene.Scene configuration
    camera_faults: {...}                 # optional, sim_hw.camera_faults.CameraFaultConfig fields
    obstacles: [{x: [0.3, 0.7], y: [0.6, 1.0], appear: 0, remove: 8, velocity: [0, 0]}]   # optional:
                                         # boxes for the fakes' range sensors and bumpers only (not drawn
                                         # by the fake camera), on the world's time (sim_hw.sonar)
    camera_sensor: {noise_std: 1.0, seed: 0}   # optional: the fake camera's sensor (OmniRenderer options:
                                         # noise_std and blur_sigma in grey levels / px, exposure,
                                         # exposure_jitter, seed). A real sensor never repeats a frame bit
                                         # for bit, so the vision process can tell a frozen camera.
    rover_boot: {prearm_s: 40}           # optional, the fake rover's boot (sim_hw.fake_rover.RoverBoot:
                                         # initialising_s, manual_arm_s, prearm_s, prearm_report_s, in s
                                         # since power-on; or 'sitl'). Absent: the fast boot of SIL (arms
                                         # 0.2 s after power-on).
"""

from __future__ import annotations

import ast
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot_driver.config_paths import resolve_config
from robot_driver.safe_yaml import load_yaml

GOAL_POSE = (0.0, 0.0, math.pi / 2)  #: the paper's q_d (m, m, rad)

_KEYS = {
    "name",
    "description",
    "start",
    "goal",
    "camera",
    "base",
    "frame_rate",
    "world",
    "scene",
    "camera_faults",
    "camera_sensor",
    "obstacles",
    "rover_boot",
}

#: The fields of ``camera_sensor`` and their checks (all are OmniRenderer keyword arguments).
_SENSOR_KEYS = ("noise_std", "blur_sigma", "exposure", "exposure_jitter", "seed")


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file and the field."""


#: a file given as a path, or as a name in ``config/<kind>/`` (the project's one resolver)
resolve = resolve_config


_MAX_EXPR = 200  #: longest expression accepted (characters)


def _short(v: Any, n: int = 60) -> str:
    """``repr(v)``, shortened to about ``n`` characters for error messages."""
    try:
        r = repr(v)
    except ValueError:  # an int too long to print
        return f"<an integer of {v.bit_length()} bits>"
    if len(r) <= n:
        return r
    return r[: n - 5] + "...'" if r.startswith("'") else r[:n] + "..."


def _eval_number(v: Any, source: str, where: str) -> float:
    """A number, or a small arithmetic expression of numbers, ``pi`` and ``sqrt(...)`` (at most
    200 characters). Anything else — too long, too deep, not finite — is a :class:`ScenarioError`
    naming ``source`` and ``where``."""
    if isinstance(v, bool):
        raise ScenarioError(f"{source}: {where}: expected a number, got {_short(v)}")
    try:
        if isinstance(v, int | float):
            out = float(v)
        elif isinstance(v, str):
            if len(v) > _MAX_EXPR:
                raise ValueError("too long")
            out = float(_safe_eval(ast.parse(v.strip(), mode="eval").body))
        else:
            raise ScenarioError(f"{source}: {where}: expected a number, got {_short(v)}")
    except (
        SyntaxError,
        ValueError,
        TypeError,
        ZeroDivisionError,
        OverflowError,
        RecursionError,
        MemoryError,
    ) as exc:
        raise ScenarioError(
            f"{source}: {where}: expected a number or an expression of numbers, pi and sqrt "
            f"(at most {_MAX_EXPR} characters), got {_short(v)}"
        ) from exc
    if not math.isfinite(out):
        raise ScenarioError(f"{source}: {where}: expected a finite number, got {_short(v)}")
    return out


def _safe_eval(node: ast.AST) -> float:
    if (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int | float)
        and not isinstance(node.value, bool)
    ):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == "pi":
        return math.pi
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        v = _safe_eval(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add | ast.Sub | ast.Mult | ast.Div):
        a, b = _safe_eval(node.left), _safe_eval(node.right)
        ops = {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}
        return ops[type(node.op)] if type(node.op) in ops else a / b
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "sqrt"
        and len(node.args) == 1
        and not node.keywords
    ):
        return math.sqrt(_safe_eval(node.args[0]))
    raise ValueError("unsupported expression")


def _pose(v: Any, source: str, where: str) -> tuple[float, float, float]:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise ScenarioError(f"{source}: {where}: expected [x, y, theta] (m, m, rad), got {v!r}")
    return tuple(_eval_number(e, source, f"{where}[{i}]") for i, e in enumerate(v))  # type: ignore[return-value]


@dataclass(frozen=True)
class Scenario:
    """One SIL scenario. ``world`` is a :class:`sim_hw.world.WorldConfig` with ``start_pose`` = ``start``;
    ``scene_config`` the mapping for :meth:`sim_hw.scene.Scene.from_config` (build it with :meth:`scene`)."""

    name: str
    start: tuple[float, float, float]  #: m, m, rad (world frame)
    goal: tuple[float, float, float]  #: always (0, 0, π/2)
    camera: str  #: camera configuration name or path
    base: str  #: fake base model, e.g. "p3dx"
    frame_rate: float  #: Hz
    world: Any  #: sim_hw.world.WorldConfig
    scene_config: dict = field(repr=False)
    camera_faults: dict = field(default_factory=dict, repr=False)
    camera_sensor: dict = field(default_factory=dict)  #: OmniRenderer keyword arguments (sensor model)
    obstacles: tuple = ()  #: sim_hw.sonar.MovingBox: boxes for the range sensors and bumpers only
    rover_boot: Any = None  #: sim_hw.fake_rover.RoverBoot for the fake rover, None: the fast SIL boot
    description: str = ""
    source: str = ""

    def scene(self):  # -> sim_hw.scene.Scene
        """The scene (textures and all) built from ``scene_config``. Painting the textures takes most of a
        second, so the last few scenes built in this process are kept and shared: the scene is read-only
        to its users (renderers, free-floor checks); the moving obstacles live in ``obstacles``."""
        import json

        from sim_hw.scene import Scene

        key = json.dumps([self.source, self.scene_config], sort_keys=True, default=repr)
        scene = _SCENES.pop(key, None)
        if scene is None:
            scene = Scene.from_config(self.scene_config, source=f"{self.source}: scene")
        _SCENES[key] = scene  # the newest last
        while len(_SCENES) > _SCENES_KEPT:
            _SCENES.pop(next(iter(_SCENES)))
        return scene

    def fault_config(self):  # -> sim_hw.camera_faults.CameraFaultConfig
        """The ``camera_faults`` section as a :class:`sim_hw.camera_faults.CameraFaultConfig`."""
        from sim_hw.camera_faults import CameraFaultConfig

        return CameraFaultConfig.from_dict(self.camera_faults, source=f"{self.source}: camera_faults")

    def camera_path(self) -> Path:
        """The camera YAML: ``camera`` as a path, or a name in ``config/cameras/``; a relative path is
        looked up next to the scenario file too."""
        p = Path(self.camera)
        if not p.is_absolute() and self.source and (Path(self.source).parent / p).is_file():
            return Path(self.source).parent / p
        return resolve(self.camera, "cameras")


_SCENES: dict[str, Any] = {}  #: scene_config (as JSON) -> Scene, the newest last
_SCENES_KEPT = 2


def load_scenario(path_or_name: str | os.PathLike[str]) -> Scenario:
    """Read a scenario from a path or a name in ``config/scenarios/``; errors name the file and field."""
    path = resolve(path_or_name, "scenarios")
    src = str(path)
    try:
        data = load_yaml(path)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ScenarioError(f"{src}: cannot read the scenario: {exc}") from exc
    return scenario_from_dict(data, source=src)


def scenario_from_dict(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping (see the module docstring)."""
    from sim_hw.scene import Scene, SceneConfigError
    from sim_hw.world import WorldConfig

    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping of scenario fields, got {type(data).__name__}")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ScenarioError(
            f"{source}: unknown field(s) {', '.join(map(str, unknown))}; known: {', '.join(sorted(_KEYS))}"
        )
    for key in ("start", "camera", "scene"):
        if key not in data:
            raise ScenarioError(f"{source}: field {key!r} is missing")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: field 'name': expected a non-empty string, got {name!r}")
    start = _pose(data["start"], source, "start")
    goal = _pose(data.get("goal", [0, 0, "pi/2"]), source, "goal")
    if any(abs(a - b) > 1e-9 for a, b in zip(goal, GOAL_POSE, strict=True)):
        raise ScenarioError(
            f"{source}: field 'goal': the world frame is the goal frame, so the goal must be "
            f"(0, 0, pi/2), got {goal}"
        )
    camera = data["camera"]
    if not isinstance(camera, str) or not camera:
        raise ScenarioError(
            f"{source}: field 'camera': expected a camera configuration name or path, got {camera!r}"
        )
    base = data.get("base", "p3dx")
    if not isinstance(base, str) or not base:
        raise ScenarioError(f"{source}: field 'base': expected a base model name, got {base!r}")
    rate = _eval_number(data.get("frame_rate", 15.0), source, "frame_rate")
    if not 0 < rate <= 1000:
        raise ScenarioError(f"{source}: field 'frame_rate': expected a rate in (0, 1000] Hz, got {rate!r}")
    wd = data.get("world") or {}
    if not isinstance(wd, dict):
        raise ScenarioError(f"{source}: field 'world': expected a mapping of world parameters, got {wd!r}")
    if "start_pose" in wd:
        raise ScenarioError(f"{source}: field 'world.start_pose': give the start pose in 'start' instead")
    try:
        world = WorldConfig.from_dict({**wd, "start_pose": start}, source=f"{source}: world")
    except (TypeError, ValueError, OverflowError) as exc:
        msg = str(exc)
        raise ScenarioError(msg if source in msg else f"{source}: world: {msg}") from exc
    scene_cfg = data["scene"]
    if not isinstance(scene_cfg, dict):
        raise ScenarioError(f"{source}: field 'scene': expected a scene mapping, got {scene_cfg!r}")
    faults = data.get("camera_faults") or {}
    if not isinstance(faults, dict):
        raise ScenarioError(f"{source}: field 'camera_faults': expected a mapping, got {faults!r}")
    from sim_hw.camera_faults import CameraFaultConfig

    try:
        CameraFaultConfig.from_dict(faults, source=f"{source}: camera_faults")
    except (TypeError, ValueError) as exc:
        raise ScenarioError(str(exc)) from exc
    sensor = data.get("camera_sensor") or {}
    if not isinstance(sensor, dict):
        raise ScenarioError(f"{source}: field 'camera_sensor': expected a mapping, got {sensor!r}")
    unknown = sorted(set(sensor) - set(_SENSOR_KEYS))
    if unknown:
        raise ScenarioError(
            f"{source}: field 'camera_sensor': unknown field(s) {', '.join(map(str, unknown))}; "
            f"known: {', '.join(_SENSOR_KEYS)}"
        )
    sensor_checked: dict = {}
    for key, value in sensor.items():
        if key == "seed":
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ScenarioError(
                    f"{source}: field 'camera_sensor.seed': expected a non-negative integer, got {value!r}"
                )
            sensor_checked[key] = value
            continue
        v = _eval_number(value, source, f"camera_sensor.{key}")
        if not (math.isfinite(v) and 0.0 <= v <= 255.0) or (key == "exposure" and v == 0.0):
            raise ScenarioError(
                f"{source}: field 'camera_sensor.{key}': expected a finite number in "
                f"{'(0' if key == 'exposure' else '[0'}, 255], got {value!r}"
            )
        sensor_checked[key] = v
    rover_boot = None
    if data.get("rover_boot") is not None:
        from sim_hw.fake_rover import RoverBoot

        try:
            rover_boot = RoverBoot.from_value(data["rover_boot"], f"{source}: field 'rover_boot'")
        except ValueError as exc:
            raise ScenarioError(str(exc)) from exc
    # geometry checks without painting textures: the start and the goal must be free floor with margin
    try:
        probe = Scene.from_config(scene_cfg, source=f"{source}: scene", textures=False)
    except SceneConfigError as exc:
        raise ScenarioError(str(exc)) from exc
    margin = 0.3
    for label, (x, y, _) in (("start", start), ("goal", goal)):
        if not probe.contains_free(x, y, margin):
            raise ScenarioError(
                f"{source}: field {label!r}: ({x:.3f}, {y:.3f}) m is not free floor at least {margin} m "
                "from the walls and objects of the scene"
            )
    from sim_hw.sonar import parse_moving_obstacles

    try:
        obstacles = tuple(parse_moving_obstacles(data.get("obstacles"), source))
    except ValueError as exc:
        raise ScenarioError(str(exc)) from exc
    desc = data.get("description", "")
    scenario = Scenario(
        name=name,
        start=start,
        goal=GOAL_POSE,
        camera=camera,
        base=base,
        frame_rate=rate,
        world=world,
        scene_config=scene_cfg,
        camera_faults=faults,
        camera_sensor=sensor_checked,
        obstacles=obstacles,
        rover_boot=rover_boot,
        description=str(desc),
        source=source,
    )
    try:
        scenario.camera_path()
    except FileNotFoundError as exc:
        raise ScenarioError(f"{source}: field 'camera': {exc}") from exc
    return scenario
