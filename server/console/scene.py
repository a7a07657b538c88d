"""The viser 3D view (SPEC §6): view-only, on its own loopback port, drawn from the
latest telemetry at ~30 Hz by its own thread (never from inside the loop).

The operator's view, not a scene editor: seen from above (the arms are planar) with
the robot filling it, one colour per arm (upper blue, lower green) tinted red as
that arm nears a singularity, the beam bent by the (magnified) deflection over a
ghost of the undeflected one, a live x_b readout in millimetres, commanded (dark
blue) and actual (orange) tip-velocity arrows, and a short tip trail.  viser's own
panel and keys are taken out by the page that embeds it (routers/view.py).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from server.console.messages import TelemetryMsg
from server.console.periodic import every
from server.control.limits import LimitConfig
from server.control.model import ArmParams, Chain, chain_jacobian, chain_points, redundant_chain

log = logging.getLogger(__name__)

P = ArmParams()
CHAINS = {2: P.chain, 3: redundant_chain(P)}  # by the number of links
LAYER = {"u": 0.05, "l": -0.05}
ARROW_S = 1.0  # arrow length per m/s (full stick 0.1 m/s → 10 cm)
# one colour per arm far from a singularity, each tinted toward red at one
ARM_COLOUR = {"u": np.array([37, 99, 235]), "l": np.array([22, 163, 74])}
NEAR = np.array([220, 38, 38])  # a kinematic singularity (links aligned)
ALGORITHMIC = (124, 58, 237)  # a 3-link arm at an algorithmic one (SPEC §4.5)
TARGET_NOW, TARGET_DONE, TARGET_LATER = (234, 88, 12), (22, 163, 74), (148, 163, 184)
BEAM_L = 0.4  # m, drawn toward -y; its tip is the base point
# Top-down: the arms reach 0.5 m from the base, the beam 0.4 m behind it.
CAMERA = {"position": (0.0, 0.05, 0.95), "look_at": (0.0, 0.05, 0.0), "up": (0.0, 1.0, 0.0)}


class Scene:
    def __init__(
        self,
        host: str,
        port: int,
        source: Callable[[], TelemetryMsg | None],
        rate_hz: float = 30.0,
        limits: Callable[[], LimitConfig] | None = None,
        targets: Callable[[], dict | None] | None = None,
        chains: dict[str, Chain] | None = None,
    ) -> None:
        self.chains = chains or {"u": P.chain, "l": P.chain}  # the model file's (Settings.arms)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        # (its panel is hidden in the operator's page anyway: routers/view.py)
        self.server.gui.configure_theme(show_logo=False, show_share_button=False)
        self.source = source
        self.limits = limits  # the joints' ranges in force, drawn at the shoulders
        self._drawn_limits: LimitConfig | None = None
        self.targets = targets  # a training attempt's (SPEC §13), while one runs
        self._drawn_targets: tuple | None = None
        self._target_handles: list = []
        self.magnification = 20.0
        self.period = 1.0 / rate_hz
        self.trails = {a: deque(maxlen=150) for a in LAYER}
        self.frames = 0
        sc = self.server.scene
        sc.set_up_direction("+z")
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = CAMERA["position"], CAMERA["look_at"], CAMERA["up"]
        cam.fov = math.radians(50.0)
        sc.add_grid(
            "/grid",
            width=1.2,
            height=1.0,
            cell_size=0.05,
            section_size=0.1,
            position=(0.0, 0.05, -0.12),
        )
        # The undeflected beam, a ghost; the deflected one is drawn over it each frame.
        sc.add_box(
            "/beam_ghost",
            color=(150, 150, 150),
            dimensions=(0.004, BEAM_L, 0.02),
            position=(0.0, -BEAM_L / 2, -0.06),
            opacity=0.35,
        )
        self.beam = sc.add_box("/beam", color=(161, 98, 7), dimensions=(1.0, 0.006, 0.02))
        # Each shoulder's frame moves with the base: its reach circle and joint 1's range
        self.shoulders = {a: sc.add_frame(f"/shoulder_{a}", show_axes=False) for a in LAYER}
        self._reach: dict[str, int] = {}  # the links each arm's reach circle was drawn for
        self.base = sc.add_box("/base", color=(71, 85, 105), dimensions=(0.04, 0.04, 0.13))
        self.label = sc.add_label("/deflection", "", position=(0.1, -0.12, 0.1))
        # Fixed meshes moved by pose and scale each frame: cheap for the browser, where
        # re-creating geometry 30 times a second is not.
        self.links = {
            (a, k): sc.add_box(
                f"/arm_{a}/link{k}", color=tuple(ARM_COLOUR[a]), dimensions=(1.0, 0.018, 0.018)
            )
            for a in LAYER
            for k in (1, 2, 3)  # (link 3: a 3-link upper arm's; hidden otherwise)
        }
        # The phantom (SPEC §12): the robot when the current input lands onboard,
        # translucent, its base at its predicted deflection; hidden while the link
        # delays nothing.
        self.phantom_base = sc.add_box(
            "/phantom/base",
            color=(71, 85, 105),
            dimensions=(0.04, 0.04, 0.13),
            opacity=0.3,
            visible=False,
        )
        self.phantom_links = {
            (a, k): sc.add_box(
                f"/phantom/arm_{a}/link{k}",
                color=tuple(ARM_COLOUR[a]),
                dimensions=(1.0, 0.018, 0.018),
                opacity=0.3,
                visible=False,
            )
            for a in LAYER
            for k in (1, 2, 3)
        }
        # its band (SPEC §12): a translucent sphere at each phantom tip, its radius the
        # band's, magnified as the deflection is (a millimetre is not seen at arm scale)
        self.band_spheres = {
            a: sc.add_icosphere(
                f"/phantom/band_{a}",
                radius=1.0,
                color=(100, 116, 139),
                opacity=0.18,
                visible=False,
                cast_shadow=False,
            )
            for a in LAYER
        }
        self.arrows = {
            (a, k): sc.add_box(f"/arm_{a}/{k}_velocity", color=c, dimensions=(1.0, 0.004, 0.004))
            for a in LAYER
            for k, c in (("commanded", (40, 90, 230)), ("actual", (240, 140, 20)))
        }

        @self.server.on_client_connect
        def _camera(client: viser.ClientHandle) -> None:  # from above, on every load
            client.camera.position = CAMERA["position"]
            client.camera.look_at = CAMERA["look_at"]
            client.camera.up_direction = CAMERA["up"]

        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=every,
            args=(self.period, self._frame, self._stop, "3D view update"),
            name="trep-scene",
            daemon=True,
        )
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()

    def _frame(self) -> None:
        msg = self.source()
        if msg is None or not msg.state:
            return
        if not self.server.get_clients():
            # Nobody watches: drawing for no one cost an idle console a tenth of a core.
            # The trail is kept, so whoever opens the view sees the recent path at once.
            self._follow(msg.state)
            return
        self.draw(msg.state)
        self.draw_phantom(msg.predicted)
        self.frames += 1

    def _follow(self, s: dict[str, float]) -> None:
        xb = (s.get("x_b") or 0.0) * self.magnification
        for arm in LAYER:
            self.trails[arm].append(self._arm(s, arm, xb)[3][-1])

    def _arm(
        self, s: dict[str, float], arm: str, xb: float
    ) -> tuple[int, list[float], Chain, list[np.ndarray]]:
        """An arm as drawn: its links, joint angles, chain and joint points (base to tip)."""
        n = 3 if arm == "u" and f"q_{arm}3" in s else 2
        q = [s[f"q_{arm}{i}"] for i in range(1, n + 1)]
        ch = self._chain(arm, n)
        base = np.array([xb, 0.0, LAYER[arm]])
        return n, q, ch, [base + np.array([*p, 0.0]) for p in chain_points(ch, q)]

    def draw_phantom(self, p: dict[str, Any] | None) -> None:
        if p is None:
            if self.phantom_base.visible:
                with self.server.atomic():
                    self.phantom_base.visible = False
                    for box in [*self.phantom_links.values(), *self.band_spheres.values()]:
                        box.visible = False
            return
        band = p.get("band")
        r = band.get("tip_mm") if isinstance(band, dict) else None
        xb = (p.get("x_b") or 0.0) * self.magnification
        with self.server.atomic():
            self.phantom_base.visible = True
            self.phantom_base.position = (xb, 0.0, 0.0)
            for arm, z in LAYER.items():
                n = 3 if arm == "u" and self.chains[arm].links == 3 else 2
                q = [p.get(f"q_{arm}{i}") or 0.0 for i in range(1, n + 1)]
                pts = chain_points(self._chain(arm, n), q)
                joints = [np.array([xb, 0.0, z + 0.002]) + np.array([*pt, 0.0]) for pt in pts]
                _place_links(self.phantom_links, arm, n, joints)
                sphere = self.band_spheres[arm]
                sphere.visible = r is not None
                if r is not None:  # (at least 3 mm: a band of nothing is still seen there)
                    sphere.position = tuple(joints[-1])
                    sphere.scale = max(r * 1e-3 * self.magnification, 0.003)

    def draw(self, s: dict[str, float]) -> None:
        xb = (s.get("x_b") or 0.0) * self.magnification
        trail_frame = self.frames % 6 == 0  # the trail is redrawn at 5 Hz
        with self.server.atomic():
            self.base.position = (xb, 0.0, 0.0)
            _place(self.beam, np.array([0.0, -BEAM_L, -0.06]), np.array([xb, 0.0, -0.06]))
            x_mm = (s.get("x_b") or 0.0) * 1e3
            self.label.text = f"x_b {x_mm:+.3f} mm (drawn ×{self.magnification:g})"
            self._guides(s, xb)
            self._targets()
            for arm in LAYER:
                n, q, ch, joints = self._arm(s, arm, xb)
                tip = joints[-1]
                colour = _colour(arm, s, n, ch.lengths[0] * ch.lengths[1])
                _place_links(self.links, arm, n, joints)
                for k in range(1, n + 1):
                    self.links[(arm, k)].color = colour
                cmd = np.array([s[f"cmd_{arm}_x"], s[f"cmd_{arm}_y"], 0.0]) * ARROW_S
                dq = [s[f"dq_{arm}{i}"] for i in range(1, n + 1)]
                act = np.array([*chain_jacobian(ch, q) @ dq, 0.0]) * ARROW_S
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

    def _chain(self, arm: str, links: int) -> Chain:
        """The model's chain of this arm (the shipped one's if the frame has another
        number of links)."""
        ch = self.chains[arm]
        return ch if ch.links == links else CHAINS[links]

    def _guides(self, s: dict[str, float], xb: float) -> None:
        """The reach circle (the stretched arm's tip) and joint 1's range (an arc at the
        shoulder, redrawn when the limits change) of each arm."""
        lim = self.limits() if self.limits is not None else None
        for arm, z in LAYER.items():
            self.shoulders[arm].position = (xb, 0.0, z)
            n = 3 if arm == "u" and f"q_{arm}3" in s else 2
            if self._reach.get(arm) != n:
                self._reach[arm] = n
                self.server.scene.add_line_segments(
                    f"/shoulder_{arm}/reach",
                    _arc(sum(self._chain(arm, n).lengths), 0.0, 2 * math.pi),
                    (203, 213, 225),
                    thickness=0.0015,
                )
            if lim is not None and lim != self._drawn_limits:
                lo, hi = lim.ranges()[0]
                self.server.scene.add_line_segments(
                    f"/shoulder_{arm}/q1_range", _arc(0.035, lo, hi), (180, 83, 9), thickness=0.003
                )
        self._drawn_limits = lim

    def _targets(self) -> None:
        """A training attempt's targets, rings in each arm's shoulder frame: the one to
        reach now orange and thick, those reached green, the rest grey; redrawn as the
        attempt moves on."""
        drawn = self.targets() if self.targets is not None else None
        key = (
            None
            if drawn is None
            else (
                tuple((t["x"], t["y"], t["r"], t["arm"]) for t in drawn["targets"]),
                tuple(drawn["now"]),
                drawn["reached"],
            )
        )
        if key == self._drawn_targets:
            return
        self._drawn_targets = key
        for h in self._target_handles:
            h.remove()
        self._target_handles = []
        if drawn is None:
            return
        for i, t in enumerate(drawn["targets"]):
            now = i in drawn["now"]
            colour = TARGET_NOW if now else TARGET_DONE if i < drawn["reached"] else TARGET_LATER
            self._target_handles.append(
                self.server.scene.add_line_segments(
                    f"/shoulder_{t['arm']}/target_{i}",
                    _ring(t["x"], t["y"], t["r"]),
                    colour,
                    thickness=0.004 if now else 0.002,
                )
            )


def _ring(x: float, y: float, r: float) -> np.ndarray:
    return _arc(r, 0.0, 2 * math.pi, 48) + np.array([x, y, 0.0])


def _arc(radius: float, a0: float, a1: float, n: int = 96) -> np.ndarray:
    """Line segments (k, 2, 3) along a circle's arc from angle a0 to a1, in the x-y plane."""
    a = np.linspace(a0, a1, n + 1)
    pts = np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros_like(a)]
    return np.stack([pts[:-1], pts[1:]], axis=1)


def _colour(arm: str, s: dict[str, float], links: int, det_max: float) -> tuple[int, int, int]:
    """The arm's colour, tinted toward red near a kinematic singularity (det J, or
    |j1 × j2| of a 3-link arm, both m²); purple at a 3-link arm's algorithmic one.  The
    lower arm while nobody drives it (no tip or joint command: idle at home, stretched)
    keeps its own colour: its singularity matters only once it moves."""
    idle = (
        arm == "l"
        and s["cmd_l_x"] == 0.0
        and s["cmd_l_y"] == 0.0
        and (s["dq_cmd_l1"] == 0.0 and s["dq_cmd_l2"] == 0.0)
    )
    if idle:
        return tuple(int(c) for c in ARM_COLOUR[arm])  # type: ignore[return-value]
    if links == 3 and s.get("sing_u") == 2:
        return ALGORITHMIC
    near = 1.0 - min(abs(s[f"det_j_{arm}"]) / det_max, 1.0) ** 0.5
    far = ARM_COLOUR[arm]
    return tuple(int(c) for c in far + near * (NEAR - far))  # type: ignore[return-value]


def _place_links(boxes: dict, arm: str, n: int, joints: list[np.ndarray]) -> None:
    """An arm's n link boxes from joint to joint; a third box it lacks is hidden."""
    for k in (1, 2, 3):
        box = boxes[(arm, k)]
        if k > n:
            box.visible = False
            continue
        _place(box, joints[k - 1], joints[k])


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
