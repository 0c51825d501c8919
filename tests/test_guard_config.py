"""The guard's blocks of the base configurations: the shipped sonar rings are ARIA's, and a missing or
inconsistent geometry is refused with the file and the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from robot_driver.models import ConfigError, load_base_config

CONFIG = Path(__file__).resolve().parent.parent / "config" / "bases"


def test_p3dx_ring_is_arias():
    s = load_base_config("pioneer3dx").sensors
    assert s is not None and s.enabled and len(s.specs) == 16
    s3 = s.specs[s.sonar_index[3]]
    assert (s3.x, s3.y, math.degrees(s3.heading)) == pytest.approx((0.166, 0.027, 10.0))
    s12 = s.specs[s.sonar_index[12]]
    assert (s12.x, s12.y, math.degrees(s12.heading)) == pytest.approx((-0.255, 0.027, 170.0))
    fp = s.footprint
    assert (fp.front, fp.rear, fp.half_width) == pytest.approx((0.21, 0.301, 0.2125))
    assert [x.side for x in s.specs[:8]] == [0, 1, 1, 1, 1, 1, 1, 0]  # 0 and 7 look sideways


def test_p3at_ring_differs():
    s = load_base_config("pioneer3at").sensors
    s3 = s.specs[s.sonar_index[3]]
    assert (s3.x, s3.y) == pytest.approx((0.245, 0.027))
    assert s.footprint.front == pytest.approx(0.313)


def test_every_shipped_base_has_the_guard_on():
    for p in sorted(CONFIG.glob("*.yaml")):
        s = load_base_config(p).sensors
        assert s is not None and s.enabled and s.specs, p.name
    # the MAVLink rover: its forward rangefinder and the 19 forward sectors of OBSTACLE_DISTANCE
    s = load_base_config("ardurover").sensors
    assert s.rangefinder_index == {0: 0} and s.sector_range[:2] == (1, 19)


def _write(tmp_path, doc, name="b.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def _doc():
    return yaml.safe_load((CONFIG / "pioneer3dx.yaml").read_text())


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d["sensors"].pop("sonar"), r"b\.yaml: missing field 'sensors\.sonar'"),
        (lambda d: d.pop("footprint"), r"b\.yaml: missing field 'footprint'"),
        (lambda d: d["sensors"]["sonar"].update(count=8), r"sensors\.sonar: count is 8 but 16 units"),
        (lambda d: d["sensors"]["sonar"]["units"].__setitem__(1, [0, 0.1, 0.1, 50]),
         r"sensors\.sonar\.units\[1\]: sonar index 0 listed twice"),
        (lambda d: d["sensors"]["sonar"]["units"].__setitem__(2, [2, 148, 78, 30]),
         r"sensors\.sonar\.units\[2\]: position .* outside the footprint .* mm instead of m"),
        (lambda d: d["sensors"]["sonar"]["units"].__setitem__(2, [40, 0.1, 0.1, 30]),
         r"units\[2\]: sonar index 40 out of 0\.\.31"),
        (lambda d: d["sensors"]["sonar"].update(min_range=6.0),
         r"sensors\.sonar: min_range 6\.0 and max_range"),
        (lambda d: d["sensors"]["sonar"]["units"].__setitem__(0, [0, 0.1]), r"units\[0\]: expected \[index"),
        (lambda d: d["guard"].update(slow_margin=0.05), r"guard\.slow_margin \(0\.05\) must be >="),
        (lambda d: d["guard"].update(stop_marginn=0.1), r"guard: unknown field\(s\) stop_marginn"),
        (lambda d: d["footprint"].update(front=210), r"footprint\.front must be in \[0\.05, 5\] m"),
    ],
)
def test_bad_geometry_is_refused_with_file_and_field(tmp_path, change, match):
    doc = _doc()
    change(doc)
    with pytest.raises(ConfigError, match=match):
        load_base_config(_write(tmp_path, doc))


def test_guard_switched_off_needs_no_geometry(tmp_path):
    doc = _doc()
    doc.pop("footprint")
    doc.pop("sensors")
    doc["guard"] = {"enabled": False}
    s = load_base_config(_write(tmp_path, doc)).sensors
    assert s is not None and not s.enabled


def test_guard_deceleration_defaults_to_the_limits(tmp_path):
    doc = _doc()
    doc["guard"].pop("deceleration")
    assert load_base_config(_write(tmp_path, doc)).sensors.guard.deceleration == doc["limits"]["max_acc_v"]


def test_mavlink_sectors_and_rangefinder():
    s = load_base_config("ardurover").sensors
    first, n, a0, a1 = s.sector_range
    assert n == 19 and (a0, a1) == (-45.0, 45.0)  # 9 sectors right, ahead, 9 left
    heads = sorted(round(math.degrees(x.heading)) for x in s.specs[first:first + n])
    assert heads == list(range(-45, 50, 5))
    assert s.specs[s.rangefinder_index[0]].x == pytest.approx(0.25)
