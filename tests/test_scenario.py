"""Scenario files: the shipped ones load with the paper's numbers, bad ones fail naming file and field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from sim_hw.scenario import GOAL_POSE, ScenarioError, load_scenario, scenario_from_dict

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
SHIPPED = ["paper_section6", "behind_goal", "close_start", "far_corner"]


def test_paper_section6_is_the_papers_start_in_a_room_that_holds_it():
    sc = load_scenario("paper_section6")
    assert sc.name == "paper_section6"
    assert sc.start == (math.sqrt(2), math.sqrt(2), math.pi / 2)
    assert sc.goal == GOAL_POSE == (0.0, 0.0, math.pi / 2)
    assert sc.camera == "sim_paraboloid_640"
    assert sc.camera_path().name == "sim_paraboloid_640.yaml"
    assert sc.base == "p3dx" and sc.frame_rate == 15.0
    assert tuple(sc.world.start_pose) == sc.start and sc.world.wheel_base == pytest.approx(0.357)
    scene = sc.scene()
    rm = scene.room
    # the start, the goal and the ideal step-1 excursion (about 7 m from the goal) fit inside
    assert rm.x0 <= -7.5 and rm.x1 >= 7.5 and rm.y0 <= -7.5 and rm.y1 >= 7.5 and rm.height >= 2.5
    assert scene.contains_free(*sc.start[:2], 1.0) and scene.contains_free(0.0, 0.0, 1.0)
    assert len(scene.boxes) >= 3 and len(scene.cylinders) >= 2 and len(scene.posters) >= 2
    assert scene.landmarks.shape == (300, 3)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_by_name_and_by_path(name):
    a = load_scenario(name)
    b = load_scenario(SCENARIOS / f"{name}.yaml")
    assert a.name == b.name == name
    assert a.start == b.start and a.goal == GOAL_POSE
    assert a.camera_path().is_file()


def test_names_resolve_in_the_configured_folder(tmp_path, monkeypatch):
    (tmp_path / "scenarios").mkdir()
    data = yaml.safe_load((SCENARIOS / "close_start.yaml").read_text())
    data["name"] = "mine"
    (tmp_path / "scenarios" / "mine.yaml").write_text(yaml.safe_dump(data))
    (tmp_path / "cameras").mkdir()
    cam = (SCENARIOS.parent / "cameras" / "sim_paraboloid_640.yaml").read_text()
    (tmp_path / "cameras" / "sim_paraboloid_640.yaml").write_text(cam)
    monkeypatch.setenv("OMNISERVO_CONFIG", str(tmp_path))
    assert load_scenario("mine").name == "mine"
    with pytest.raises(FileNotFoundError, match="known: mine"):
        load_scenario("nope")


def base() -> dict:
    return yaml.safe_load((SCENARIOS / "close_start.yaml").read_text())


@pytest.mark.parametrize(
    "patch,field",
    [
        ({"start": [1, 2]}, "start"),
        ({"start": [1, "two", 0]}, "start[1]"),
        ({"start": [1, "__import__('os')", 0]}, "start[1]"),
        ({"goal": [1, 0, "pi/2"]}, "goal"),
        ({"camera": 5}, "camera"),
        ({"camera": "no_such_camera"}, "field 'camera'"),
        ({"frame_rate": 0}, "frame_rate"),
        ({"frame_rate": "fast"}, "frame_rate"),
        ({"world": {"wheel_base": -1}}, "world"),
        ({"world": {"wheels": 2}}, "world"),
        ({"world": {"start_pose": [0, 0, 0]}}, "world.start_pose"),
        ({"start": [2.0, 2.3, 0]}, "start"),  # inside crate_a
        ({"start": [3.9, 0.0, 0]}, "start"),  # against the wall
        ({"scene": {"room": {"x": [-1, 1], "y": [-1, 1]}}}, "scene.room.height"),
        ({"camera_faults": {"drop_rate": 2}}, "camera_faults"),
        ({"camera_sensor": {"noise": 1.0}}, "camera_sensor': unknown field(s) noise"),
        ({"camera_sensor": {"noise_std": -1.0}}, "camera_sensor.noise_std"),
        ({"camera_sensor": {"exposure": 0}}, "camera_sensor.exposure"),
        ({"camera_sensor": {"seed": -3}}, "camera_sensor.seed"),
        ({"camera_sensor": [1.0]}, "camera_sensor"),
        ({"speed": 3}, "unknown field"),
    ],
)
def test_bad_scenarios_name_the_file_and_field(tmp_path, patch, field):
    d = {**base(), **patch}
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert str(p) in str(exc.value) and field in str(exc.value)


def test_missing_fields_and_non_mappings(tmp_path):
    for key in ("start", "camera", "scene"):
        d = base()
        del d[key]
        with pytest.raises(ScenarioError, match=f"'{key}' is missing"):
            scenario_from_dict(d, source="s.yaml")
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load_scenario(p)
    p.write_text("start: [1, 2\n")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(p)


def test_expressions_for_angles_and_lengths():
    d = {**base(), "start": ["sqrt(2)/2", "-sqrt(2) / 2 + 1", "3*pi/4"]}
    sc = scenario_from_dict(d, source="expr")
    assert sc.start == pytest.approx((math.sqrt(2) / 2, 1 - math.sqrt(2) / 2, 3 * math.pi / 4), abs=1e-15)


def test_the_sil_camera_has_sensor_noise_so_a_repeated_frame_means_a_frozen_camera():
    """Every shipped scenario gives its fake camera sensor noise: two frames of the same pose differ, as
    on a real sensor, so the vision process's frozen-camera check (a frame repeated bit for bit) never
    fires on a robot at rest."""
    from sim_hw.omnicam import OmniRenderer

    for name in ("paper_section6", "behind_goal", "close_start", "far_corner"):
        sc = load_scenario(name)
        assert sc.camera_sensor.get("noise_std", 0.0) > 0.0, name
    sc = load_scenario("close_start")
    r = OmniRenderer(sc.camera_path(), sc.scene(), **sc.camera_sensor)
    a, b = r.render(sc.start, 0), r.render(sc.start, 1)
    assert a.shape == b.shape and (a != b).any()
    assert abs(float(a.mean()) - float(b.mean())) < 0.5  # noise, not a different picture


def test_a_scene_is_built_once_per_configuration_and_shared():
    """Painting the textures takes most of a second: a campaign's runs share one scene per configuration."""
    a, b = load_scenario("paper_section6"), load_scenario("paper_section6")
    assert a.scene() is b.scene()  # two loads of one file: one scene
    other = load_scenario("obstacle_box")
    assert other.scene() is not a.scene()
    import dataclasses

    c = dataclasses.replace(a, scene_config={**a.scene_config, "seed": 12345})  # another texture seed
    assert c.scene() is not b.scene() and c.scene().seed == 12345
