"""The viser 3D view (SPEC §6): view-only, on its own loopback port, drawn from the
latest telemetry at ~30 Hz by its own thread (never from inside the loop).

Shows the beam with its tip displaced by the (magnified) deflection, both arms
coloured by their closeness to a singularity, commanded (blue) and actual
(orange) tip-velocity arrows, and a short tip trail.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import viser

from server.console.messages import TelemetryMsg
from server.control.model import ArmParams, arm_kin, elbow, j_mul

log = logging.getLogger(__name__)

P = ArmParams()
LAYER = {"u": 0.05, "l": -0.05}
ARROW_S = 1.0  # arrow length per m/s (full stick 0.1 m/s → 10 cm)
FAR, NEAR = np.array([60, 170, 90]), np.array([230, 60, 40])  # colour far from / at a singularity


class Scene:
    def __init__(
        self,
        host: str,
        port: int,
        source: Callable[[], TelemetryMsg | None],
        rate_hz: float = 30.0,
    ) -> None:
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(
            control_layout="collapsible", show_logo=False, show_share_button=False
        )
        self.source = source
        self.magnification = 20.0
        self.period = 1.0 / rate_hz
        self.trails = {a: deque(maxlen=150) for a in LAYER}
        self.frames = 0
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid(
            "/grid",
            width=0.8,
            height=0.8,
            cell_size=0.05,
            section_size=0.1,
            position=(0.0, 0.0, -0.12),
        )
        # The beam, drawn only: 0.4 m long toward -y, its tip at the base point.
        sc.add_box(
            "/beam",
            color=(190, 180, 90),
            dimensions=(0.002, 0.4, 0.09),
            position=(0.0, -0.2, -0.05),
            opacity=0.6,
        )
        self.base = sc.add_box("/base", color=(100, 100, 115), dimensions=(0.04, 0.04, 0.13))
        self.label = sc.add_label("/magnification", "", position=(0.12, -0.05, 0.1))
        # Fixed meshes moved by pose and scale each frame: cheap for the browser, where
        # re-creating geometry 30 times a second is not.
        self.links = {
            (a, k): sc.add_box(
                f"/arm_{a}/link{k}", color=tuple(FAR), dimensions=(1.0, 0.016, 0.016)
            )
            for a in LAYER
            for k in (1, 2)
        }
        self.arrows = {
            (a, k): sc.add_box(f"/arm_{a}/{k}_velocity", color=c, dimensions=(1.0, 0.004, 0.004))
            for a in LAYER
            for k, c in (("commanded", (40, 90, 230)), ("actual", (240, 140, 20)))
        }

        @self.server.on_client_connect
        def _camera(client: viser.ClientHandle) -> None:
            client.camera.position = (0.16, -0.24, 0.34)
            client.camera.look_at = (0.0, 0.07, 0.0)

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="trep-scene", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.period
            try:
                msg = self.source()
                if msg is not None and msg.state:
                    self.draw(msg.state)
                    self.frames += 1
            except Exception:  # the view must never take the server down
                log.exception("3D view update failed")
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def draw(self, s: dict[str, float]) -> None:
        xb = (s.get("x_b") or 0.0) * self.magnification
        trail_frame = self.frames % 6 == 0  # the trail is redrawn at 5 Hz
        with self.server.atomic():
            self.base.position = (xb, 0.0, 0.0)
            self.label.text = f"deflection ×{self.magnification:g}"
            for arm, z in LAYER.items():
                q1, q2 = s[f"q_{arm}1"], s[f"q_{arm}2"]
                kin = arm_kin(P.geometry, q1, q2)
                base = np.array([xb, 0.0, z])
                elbow_ = base + np.array([*elbow(P, q1), 0.0])
                tip = base + np.array([kin.x, kin.y, 0.0])
                near = 1.0 - min(abs(s[f"det_j_{arm}"]) / (P.l1 * P.l2), 1.0) ** 0.5
                colour = tuple(int(c) for c in FAR + near * (NEAR - FAR))
                for k, (a, b) in ((1, (base, elbow_)), (2, (elbow_, tip))):
                    _place(self.links[(arm, k)], a, b)
                    self.links[(arm, k)].color = colour
                cmd = np.array([s[f"cmd_{arm}_x"], s[f"cmd_{arm}_y"], 0.0]) * ARROW_S
                act = np.array([*j_mul(kin, s[f"dq_{arm}1"], s[f"dq_{arm}2"]), 0.0]) * ARROW_S
                _place(self.arrows[(arm, "commanded")], tip, tip + cmd)
                _place(self.arrows[(arm, "actual")], tip, tip + act)
                trail = self.trails[arm]
                trail.append(tip)
                if trail_frame and len(trail) > 1:
                    pts = np.array(trail)
                    self.server.scene.add_line_segments(
                        f"/trail_{arm}",
                        np.stack([pts[:-1], pts[1:]], axis=1),
                        (150, 150, 150),
                        thickness=0.002,
                    )


def _place(box, a: np.ndarray, b: np.ndarray) -> None:
    """A unit-length box stretched from a to b (in the x-y plane)."""
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    box.visible = length > 1e-4
    if not box.visible:
        return
    ang = math.atan2(d[1], d[0])
    box.position = tuple((a + b) / 2.0)
    box.wxyz = (math.cos(ang / 2.0), 0.0, 0.0, math.sin(ang / 2.0))
    box.scale = (length, 1.0, 1.0)
