"""The live view: a Foxglove WebSocket server (foxglove-sdk) fed with the run's bus traffic.

Every topic of the run is forwarded as it crossed the bus (ROS 2 CDR with its ``ros2msg`` schema), so
Foxglove shows the camera image (``/camera/image``, CompressedImage), odometry (``/base/odom``), the
velocity commands, and plots of any field (y1, y2, s, d̂ of ``/controller/state``, ground truth in SIL).
The matched features go out as ``/vision/features`` (``foxglove.ImageAnnotations``: the current
features yellow, their goal positions red), to overlay on the image. Connect Foxglove to ``ws://127.0.0.1:<port>``.

The server listens on loopback only: a Foxglove WebSocket has no authentication, and the bus's rule is
that nobody without the run's certificate reads the camera. Watch a run from a workstation by running
the live view there (``omniservo run --viz`` on the workstation's host of the run), or reach a remote one
through an SSH tunnel.
"""

from __future__ import annotations

import threading

from omniservo import messages as M
from omniservo.bus import Bus, BusConfig


def feature_points(m: M.EpipolarMeasurement) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(current, goal) pixel positions (px) of a measurement's matched features, pairwise."""

    def pairs(uv) -> list[tuple[float, float]]:
        return [(float(uv[i]), float(uv[i + 1])) for i in range(0, len(uv) - 1, 2)]

    return pairs(m.current_uv), pairs(m.goal_uv)


class LiveView:
    """Subscribes to ``omniservo/<run_id>/**`` (connecting to ``endpoint``) and serves it on ``port``."""

    def __init__(self, run_id: str, endpoint: str | None = None, port: int = 8765, host: str = "127.0.0.1",
                 mode: str = "peer"):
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
        self._lock = threading.Lock()
        from foxglove.channels import ImageAnnotationsChannel

        self._features = ImageAnnotationsChannel("/vision/features")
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

    def close(self) -> None:
        self.bus.close()
        try:
            self.server.stop()
        except Exception:
            pass
