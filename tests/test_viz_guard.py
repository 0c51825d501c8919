"""The live view's obstacle guard: the base's range sensors and the guard's state drawn as a Foxglove
scene (footprint, stop zone, one ray per sensor, the state), next to the forwarded Range and guard/state
topics."""

from __future__ import annotations

import math

import pytest
from waits import until

from omniservo import messages as M


def test_live_view_draws_the_guard_s_sensors_and_state_as_a_scene():
    """Given the run's base file, range readings and the guard's state become a foxglove SceneUpdate in
    base_link: the footprint, the stop zone in the state's colour, one ray per sensor from where it sits
    to its reading (no farther than its range), the state as text."""
    import foxglove.messages

    from omniservo.viz import LiveView, guard_scene, sensor_rays
    from robot_driver.models import load_base_config

    sen = load_base_config("pioneer3dx").sensors
    rays = sensor_rays(sen, {"sonar3": 0.5, "sonar0": 9.0})  # sonar0 beyond its 5 m: no echo, at 5 m
    by = {n: (a, b, e) for n, a, b, e in rays}
    assert set(by) == {"sonar0", "sonar3"}
    (ax, ay), (bx, by3), echo = by["sonar3"]
    assert echo and math.hypot(bx - ax, by3 - ay) == pytest.approx(0.5) and bx > ax  # ahead, 10° left
    (ax, ay), (bx, by0), echo = by["sonar0"]
    assert not echo and by0 - ay == pytest.approx(5.0) and bx == pytest.approx(ax)  # straight left
    scene = guard_scene(foxglove.messages, sen, {"sonar3": 0.5}, "stopped", "stop zone: 0.08 m", 5 * 10**9)
    assert isinstance(scene, foxglove.messages.SceneUpdate)
    view = LiveView("viz-guard", None, port=0, base="pioneer3dx")
    try:
        assert view._scene is not None
        view._scene.log(scene)  # the typed channel takes it
        view.bus.send("base/range/sonar3", M.Range, frame_id="sonar3", max_range=5.0, range=0.4)
        view.bus.send("guard/state", M.GuardState, state="slowing", reason="slow zone: 0.3 m")
        assert until(lambda: view._latest.get("sonar3") == pytest.approx(0.4)
                     and view._guard_state[0] == "slowing" and view.scenes_sent >= 1)
    finally:
        view.close()
    plain = LiveView("viz-plain", None, port=0)  # without the base file: forwarded only, no scene
    try:
        assert plain._scene is None
    finally:
        plain.close()
