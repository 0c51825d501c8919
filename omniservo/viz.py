"""The live view: a Foxglove WebSocket server (foxglove-sdk) fed with the run's bus traffic.

Every topic of the run is forwarded as it crossed the bus (ROS 2 CDR with its ``ros2msg`` schema), so
Foxglove shows the camera image (``/camera/image``, CompressedImage), odometry (``/base/odom``), the
velocity commands, and plots of any field (y1, y2, s, d̂ of ``/controller/state``, ground truth in SIL).
The matched features go out as ``/vision/features`` (``foxglove.ImageAnnotations``: the current
features yellow, their goal positions red), to overlay on the image. Connect Foxglove to ``ws://127.0.0.1:<port>``.

The obstacle guard: its range readings (``/base/range/<sensor>``, ``sensor_msgs/Range``: plot
``.range``) and its state (``/guard/state``: plot ``.nearest_m``) are forwarded like every topic; given
the run's base configuration (``base=``), the live view also draws them in the 3D panel as
``/guard/scene`` (``foxglove.SceneUpdate`` in frame ``base_link``, at most every 0.1 s): the footprint,
its stop zone coloured by the guard's state, each sensor's latest reading as a ray from where it sits on
the robot, and the state as text.

The server listens on loopback only: a Foxglove WebSocket has no authentication, and the bus's rule is
that nobody without the run's certificate reads the camera. Watch a run from a workstation by running
the live view there (``omniservo run --viz`` on the workstation's host of the run), or reach a remote one
through an SSH tunnel.
"""

from __future__ import annotations

import math
import threading

from omniservo import messages as M
from omniservo.bus import Bus, BusConfig


def feature_points(m: M.EpipolarMeasurement) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(current, goal) pixel positions (px) of a measurement's matched features, pairwise."""

    def pairs(uv) -> list[tuple[float, float]]:
        return [(float(uv[i]), float(uv[i + 1])) for i in range(0, len(uv) - 1, 2)]

    return pairs(m.current_uv), pairs(m.goal_uv)


class LiveView:
    """Subscribes to ``omniservo/<run_id>/**`` (connecting to ``endpoint``) and serves it on ``port``.

    With an endpoint the view is a zenoh **client** of that session (the launcher's), which routes every
    topic to it: the view sees exactly what the launcher sees, whatever links gossip made or did not."""

    def __init__(self, run_id: str, endpoint: str | None = None, port: int = 8765, host: str = "127.0.0.1",
                 mode: str = "client", base: str | None = None):
        import foxglove

        from omniservo.bus import BusError, is_loopback

        if not is_loopback(host):
            raise BusError(f"live view on {host}: refused, the Foxglove WebSocket is not authenticated; "
                           "serve it on 127.0.0.1 and tunnel to it")
        self._fg = foxglove
        self._mode = mode if endpoint else "peer"
        self.server = foxglove.start_server(name=f"omniservo {run_id}", host=host, port=port)
        self.url = f"ws://{host}:{self.server.port}"
        self._channels: dict[str, object] = {}
        self.forwarded: dict[str, int] = {}  #: topic -> messages logged to its channel
        self._lock = threading.Lock()
        from foxglove.channels import ImageAnnotationsChannel

        self._features = ImageAnnotationsChannel("/vision/features")
        self._guard_sensors = None  #: the base's range sensors and footprint, for /guard/scene
        self._latest: dict[str, float] = {}  #: sensor name -> latest range (m)
        self._guard_state = ("", "")  #: (state, reason) of the latest guard/state
        self._next_scene = 0
        self._scene = None
        self.scenes_sent = 0  #: /guard/scene updates published
        if base:
            from robot_driver.models import load_base_config

            sensors = load_base_config(base).sensors
            if sensors is not None and sensors.specs:
                from foxglove.channels import SceneUpdateChannel

                self._guard_sensors = sensors
                self._scene = SceneUpdateChannel("/guard/scene")
        # every fixed topic's channel exists before a client can connect, so the first advertisement a
        # client gets lists them all: a channel made while a client was still connecting could be missed
        # by that client for good (seen on a busy machine: one of camera, odometry, controller state
        # never offered); per-sensor and per-node topics are made as they first arrive
        for topic, type_name in M.TOPICS.items():
            if topic not in ("heartbeat", "base/range"):
                with self._lock:
                    self._channel(topic, type_name)
        self.bus = Bus(BusConfig(run_id=run_id, connect=(endpoint,) if endpoint else (), mode=self._mode))
        self.bus.subscribe("**", self._forward)

    def attach(self, endpoint: str) -> None:
        """Connect to a launcher's endpoint once it is known."""
        old = self.bus
        self.bus = Bus(BusConfig(run_id=old.run_id, connect=(endpoint,), mode=self._mode))
        self.bus.subscribe("**", self._forward)
        old.close()

    def _channel(self, topic: str, type_name: str):
        ch = self._channels.get(topic)
        if ch is None:
            cls = M.type_by_name(type_name)
            ch = self._fg.Channel(
                "/" + topic,
                message_encoding="cdr",
                schema=self._fg.Schema(name=cls.ros_type, encoding="ros2msg", data=cls.schema_text.encode()),
            )
            self._channels[topic] = ch
        return ch

    def _annotations(self, m: M.EpipolarMeasurement):
        """The matched features of a measurement as image annotations: current (yellow) and goal (red)."""
        fm = self._fg.messages
        ts = fm.Timestamp(sec=m.stamp // 10**9, nsec=m.stamp % 10**9)

        cur, goal = feature_points(m)

        def pts(xy):
            return [fm.Point2(x=x, y=y) for x, y in xy]

        return fm.ImageAnnotations(
            points=[
                fm.PointsAnnotation(
                    timestamp=ts,
                    type=fm.PointsAnnotationType.Points,
                    points=pts(cur),
                    outline_color=fm.Color(r=1.0, g=1.0, b=0.0, a=1.0),
                    thickness=4.0,
                ),
                fm.PointsAnnotation(
                    timestamp=ts,
                    type=fm.PointsAnnotationType.Points,
                    points=pts(goal),
                    outline_color=fm.Color(r=1.0, g=0.0, b=0.0, a=1.0),
                    thickness=3.0,
                ),
            ]
        )

    def _forward(self, r) -> None:
        try:
            with self._lock:
                self._channel(r.topic, r.type_name).log(r.payload, log_time=r.receive_ns)
                self.forwarded[r.topic] = self.forwarded.get(r.topic, 0) + 1
            if self._scene is not None and (r.topic.startswith("base/range/") or r.topic == "guard/state"):
                self._guard_topic(r)
            if r.topic == "vision/measurement":
                m = r.decode()
                pts = [
                    {"x": float(m.current_uv[i]), "y": float(m.current_uv[i + 1])}
                    for i in range(0, len(m.current_uv), 2)
                ]
                self._features.log(
                    {
                        "timestamp": {"sec": m.stamp // 10**9, "nsec": m.stamp % 10**9},
                        "points": [
                            {
                                "type": 1,
                                "points": pts,
                                "outline_color": {"r": 1, "g": 1, "b": 0, "a": 1},
                                "thickness": 3,
                            }
                        ],
                    },
                    log_time=r.receive_ns,
                )
        except Exception:  # a viewer problem must never disturb the run
            pass

    def _guard_topic(self, r) -> None:
        """A range reading or a guard state: kept; the scene goes out at most every SCENE_PERIOD s."""
        m = r.decode()
        if r.topic == "guard/state":
            self._guard_state = (m.state, m.reason)
        else:
            self._latest[r.topic.removeprefix("base/range/")] = float(m.range)
        if r.receive_ns < self._next_scene:
            return
        self._next_scene = r.receive_ns + int(SCENE_PERIOD * 1e9)
        scene = guard_scene(self._fg.messages, self._guard_sensors, self._latest, *self._guard_state,
                            r.receive_ns)
        self._scene.log(scene, log_time=r.receive_ns)
        self.scenes_sent += 1

    def close(self) -> None:
        self.bus.close()
        try:
            self.server.stop()
        except Exception:
            pass


# ---------------------------------------------------------------------------------------- the obstacle guard

#: s between two ``/guard/scene`` updates (the readings come at up to a few hundred a second)
SCENE_PERIOD = 0.1


Ray = tuple[str, tuple[float, float], tuple[float, float], bool]


def sensor_rays(sensors, latest: dict[str, float]) -> list[Ray]:
    """One ray per sensor of ``sensors`` (a :class:`robot_driver.models.BaseSensors`) that has a reading in
    ``latest`` (sensor name -> range m): (name, start (x, y), end (x, y), echo), body frame (m): from the
    sensor along its heading to its range, at most its ``max_range`` (echo False: nothing within it)."""
    out = []
    for sp in sensors.specs:
        r = latest.get(sp.name)
        if r is None or not math.isfinite(r):
            continue
        echo = r < sp.max_range
        d = max(min(r, sp.max_range), 0.0)
        end = (sp.x + d * math.cos(sp.heading), sp.y + d * math.sin(sp.heading))
        out.append((sp.name, (sp.x, sp.y), end, echo))
    return out


def footprint_outline(sensors, grow: float = 0.0, side: float = 0.0) -> list[tuple[float, float]]:
    """The footprint's corners (body frame, m), grown by ``grow`` ahead and behind and ``side`` beside."""
    fp = sensors.footprint
    f, r, h = fp.front + grow, fp.rear + grow, fp.half_width + side
    return [(f, h), (f, -h), (-r, -h), (-r, h)]


_STATE_RGB = {"free": (0.1, 0.7, 0.2), "slowing": (1.0, 0.6, 0.0), "stopped": (0.9, 0.1, 0.1),
              "latched": (0.6, 0.1, 0.7)}


def guard_scene(fm, sensors, latest: dict[str, float], state: str, reason: str, stamp_ns: int):
    """A ``foxglove.SceneUpdate`` in frame ``base_link``: the footprint (grey), its stop zone (coloured by
    the guard's state), each sensor's latest reading as a ray (orange: an echo; green: nothing within
    its range) and the state as text."""
    ts = fm.Timestamp(sec=stamp_ns // 10**9, nsec=stamp_ns % 10**9)

    def pt(xy, z=0.05):
        return fm.Point3(x=float(xy[0]), y=float(xy[1]), z=z)

    def rgb(c, a=1.0):
        return fm.Color(r=c[0], g=c[1], b=c[2], a=a)

    g = sensors.guard
    colour = _STATE_RGB.get(state, (0.5, 0.5, 0.5))
    lines = [
        fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=0.01,
                         points=[pt(p) for p in footprint_outline(sensors)], color=rgb((0.4, 0.4, 0.4))),
        fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=0.005,
                         points=[pt(p) for p in footprint_outline(sensors, g.stop_margin, g.side_margin)],
                         color=rgb(colour, 0.8)),
    ]
    rays = sensor_rays(sensors, latest)
    if rays:
        pts, cols = [], []
        for _name, a, b, echo in rays:
            c = rgb((1.0, 0.5, 0.0) if echo else (0.2, 0.8, 0.3), 0.9 if echo else 0.35)
            pts += [pt(a), pt(b)]
            cols += [c, c]
        lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, thickness=0.008, points=pts,
                                      colors=cols))
    text = fm.TextPrimitive(pose=fm.Pose(position=fm.Vector3(x=0.0, y=0.0, z=0.4)), billboard=True,
                            font_size=14.0, scale_invariant=True, color=rgb(colour),
                            text=f"guard {state or '?'}" + (f": {reason}" if reason else ""))
    entity = fm.SceneEntity(timestamp=ts, frame_id="base_link", id="guard", lines=lines, texts=[text])
    return fm.SceneUpdate(entities=[entity])
