"""The live session for the Foxglove app (SPEC §6.1): `trep serve --foxglove
[HOST:]PORT` runs foxglove-sdk's WebSocket server beside the console, fed from the
latest telemetry by its own thread (never from the loop):

/state   every §8.2 column and the loop's status, JSON, at the telemetry rate
/tf      foxglove.FrameTransforms: world → base → shoulders → links
/scene   foxglove.SceneUpdate: the beam, the links (coloured by closeness to a
         singularity), the tips' trail; through a delaying link the phantom's tips
         and their band (SPEC §12)
/events  the event log (what the recording holds), JSON

The same 3D channels are in every MCAP download (recording/as_mcap.py), and
docs/foxglove/trep-layout.json opens the usual plots and the 3D view.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

from server.console.messages import TelemetryMsg
from server.console.notices import Notices
from server.console.periodic import every
from server.recording import robot3d

log = logging.getLogger(__name__)

STATE_SCHEMA = {
    "title": "trep.LiveState",
    "type": "object",
    "description": "The SPEC §8.2 columns (SI units) and the control loop's status.",
    "properties": {"status": {"type": "object"}},
    "additionalProperties": {"type": ["number", "null"]},
}
EVENT_SCHEMA = {
    "title": "trep.Event",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_wall": {"type": "number"},
        "kind": {"type": "string"},
        "level": {"type": "string"},
        "text": {"type": "string"},
    },
}


class FoxgloveLive:
    """start(): the server and its feeding thread; close(): both stop."""

    def __init__(
        self,
        host: str,
        port: int,
        source: Callable[[], TelemetryMsg | None],
        notices: Notices,
        rate_hz: float = 50.0,
        tls: tuple[bytes, bytes] | None = None,
        targets: Callable[[], dict | None] | None = None,
    ) -> None:
        self.host, self.port = host, port
        self.tls = tls
        self.source, self.notices = source, notices
        self.targets = targets  # a training attempt's, while one runs
        self.period = 1.0 / rate_hz
        self.ctx = foxglove.Context()
        self.server: Any = None
        self.trail = robot3d.Trail(points=150, every=5)
        self._seen = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> FoxgloveLive:
        tls = {"tls_cert": self.tls[0], "tls_key": self.tls[1]} if self.tls else {}
        self.server = foxglove.start_server(
            name="TREP console", host=self.host, port=self.port, context=self.ctx, **tls
        )
        self.port = self.server.port  # (0 asks for a free one)
        self.state = foxglove.Channel("/state", schema=STATE_SCHEMA, context=self.ctx)
        self.events = foxglove.Channel("/events", schema=EVENT_SCHEMA, context=self.ctx)
        self.tf = FrameTransformsChannel(robot3d.TOPIC_TF, context=self.ctx)
        self.scene = SceneUpdateChannel(robot3d.TOPIC_SCENE, context=self.ctx)
        self._thread = threading.Thread(
            target=every,
            args=(self.period, self.publish, self._stop, "Foxglove publishing"),
            name="trep-foxglove",
            daemon=True,
        )
        self._thread.start()
        log.info(
            "Foxglove: open ws://%s:%d in the Foxglove app (layout: "
            "docs/foxglove/trep-layout.json)",
            self.host,
            self.port,
        )
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.server is not None:
            self.server.stop()

    def publish(self) -> None:
        msg = self.source()
        t_ns = time.time_ns()
        if msg is not None and msg.state:
            s = msg.state
            self.state.log({**s, "status": msg.status}, log_time=t_ns)
            self.tf.log(robot3d.transforms(s, t_ns), log_time=t_ns)
            drawn = self.targets() if self.targets is not None else None
            scene = robot3d.scene(s, t_ns, self.trail.add(s), drawn, msg.predicted)
            self.scene.log(scene, log_time=t_ns)
        for n in self.notices.after(self._seen):
            self.events.log(n.model_dump(), log_time=t_ns)
            self._seen = n.seq
