"""The robot as Foxglove's 3D messages (SPEC §6.1), from one §8.2 state: the same for
the live Foxglove server (console/foxglove_live.py) and the MCAP download, so a
recording opened in Foxglove shows the robot moving.

Frames: world → base (the base point, displaced by x_b along x) → arm_u / arm_l
(the two shoulders, one above the other) → arm_*_link1 (rotated by q1) →
arm_*_link2 (at the elbow, rotated by q2).  The scene: the beam (root fixed in
world, its tip at the base), each link a box in its own frame (so it moves with
the transforms), and the tips' trail in the base frame.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

from foxglove.messages import (
    Color,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from server.control.model import ArmParams

P = ArmParams()
LAYER = {"u": 0.05, "l": -0.05}
BEAM_L = 0.4
TOPIC_TF, TOPIC_SCENE = "/tf", "/scene"
COLOUR = {"u": (0.15, 0.39, 0.92), "l": (0.09, 0.64, 0.29)}
NEAR = (0.86, 0.15, 0.15)
ALGORITHMIC = (0.49, 0.23, 0.93)  # a 3-link arm at an algorithmic singularity (SPEC §4.5)


def _links(s: dict, arm: str) -> tuple[float, ...]:
    """The arm's link lengths: three for a 3-link upper arm (its state has q_u3)."""
    return (P.l1, P.l2, P.l2) if arm == "u" and "q_u3" in s else (P.l1, P.l2)


def _ts(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _z(angle: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2))


def transforms(s: dict, t_ns: int) -> FrameTransforms:
    ts = _ts(t_ns)
    x_b = s.get("x_b") or 0.0
    out = [
        FrameTransform(
            timestamp=ts,
            parent_frame_id="world",
            child_frame_id="base",
            translation=Vector3(x=x_b),
            rotation=_z(0.0),
        )
    ]
    for arm, z in LAYER.items():
        out.append(
            FrameTransform(
                timestamp=ts,
                parent_frame_id="base",
                child_frame_id=f"arm_{arm}",
                translation=Vector3(z=z),
                rotation=_z(0.0),
            )
        )
        parent, offset = f"arm_{arm}", 0.0
        for i, length in enumerate(_links(s, arm), start=1):
            out.append(
                FrameTransform(
                    timestamp=ts,
                    parent_frame_id=parent,
                    child_frame_id=f"arm_{arm}_link{i}",
                    translation=Vector3(x=offset),
                    rotation=_z(s.get(f"q_{arm}{i}") or 0.0),
                )
            )
            parent, offset = f"arm_{arm}_link{i}", length
    return FrameTransforms(transforms=out)


def _near(s: dict, arm: str) -> float:
    det = abs(s.get(f"det_j_{arm}") or 0.0)
    return 1.0 - min(det / (P.l1 * P.l2), 1.0) ** 0.5


# a training task's targets (SPEC §13): the one to reach now, those reached, the rest
TARGET_COLOUR = {
    "now": Color(r=0.92, g=0.35, b=0.05, a=1.0),
    "reached": Color(r=0.09, g=0.64, b=0.29, a=1.0),
    "later": Color(r=0.58, g=0.64, b=0.72, a=1.0),
}


def target_lines(
    targets: list[dict], now: Iterable[int] = (), reached: int = 0
) -> list[tuple[str, list[tuple[float, float, float]]]]:
    """Each target as (which: now, reached or later; its ring's points in the base frame,
    in its arm's layer)."""
    now = set(now)
    out = []
    for i, t in enumerate(targets):
        which = "now" if i in now else "reached" if i < reached else "later"
        z = LAYER[t["arm"]]
        a = [2 * math.pi * k / 48 for k in range(49)]
        pts = [(t["x"] + t["r"] * math.cos(v), t["y"] + t["r"] * math.sin(v), z) for v in a]
        out.append((which, pts))
    return out


def target_rings(
    targets: list[dict], now: Iterable[int] = (), reached: int = 0, ts: Timestamp | None = None
) -> SceneEntity:
    """A task's targets as rings in the base frame, each in its arm's layer."""
    lines = [
        LinePrimitive(
            points=[Point3(x=x, y=y, z=z) for x, y, z in pts],
            thickness=0.003 if which == "now" else 0.0015,
            color=TARGET_COLOUR[which],
        )
        for which, pts in target_lines(targets, now, reached)
    ]
    return SceneEntity(
        timestamp=ts or _ts(0), frame_id="base", id="targets", frame_locked=True, lines=lines
    )


def phantom_band(p: dict, ts: Timestamp) -> SceneEntity:
    """The phantom's tips through a delaying link (SPEC §12), each a translucent sphere
    as wide as its band (at least 4 mm across, to be seen), at its own predicted base;
    gone within 0.2 s of the last (the link set direct)."""
    band = p.get("band") if isinstance(p.get("band"), dict) else {}
    d = 2.0 * max((band.get("tip_mm") or 0.0) * 1e-3, 0.002)
    x_b = p.get("x_b") or 0.0
    spheres = [
        SpherePrimitive(
            pose=Pose(
                position=Vector3(
                    x=x_b + (p.get(f"ee_{a}_x") or 0.0), y=p.get(f"ee_{a}_y") or 0.0, z=LAYER[a]
                ),
                orientation=_z(0.0),
            ),
            size=Vector3(x=d, y=d, z=d),
            color=Color(r=0.39, g=0.45, b=0.55, a=0.3),
        )
        for a in LAYER
    ]
    return SceneEntity(
        timestamp=ts,
        frame_id="world",
        id="phantom_band",
        frame_locked=True,
        lifetime=Duration(sec=0, nsec=200_000_000),
        spheres=spheres,
    )


def scene(
    s: dict,
    t_ns: int,
    trail: dict[str, Iterable[tuple[float, float]]] | None = None,
    targets: dict | None = None,
    phantom: dict | None = None,
) -> SceneUpdate:
    """The robot; with a training attempt's `targets` ({"targets", "now", "reached"}),
    its targets too; through a delaying link, the phantom's tips and their band."""
    ts = _ts(t_ns)
    x_b = s.get("x_b") or 0.0
    beam = SceneEntity(
        timestamp=ts,
        frame_id="world",
        id="beam",
        frame_locked=True,
        cubes=[
            CubePrimitive(
                pose=Pose(position=Vector3(x=x_b / 2, y=-BEAM_L / 2, z=-0.06), orientation=_z(0.0)),
                size=Vector3(x=0.004, y=BEAM_L, z=0.02),
                color=Color(r=0.63, g=0.38, b=0.03, a=1.0),
            )
        ],
    )
    entities = [beam]
    for arm in LAYER:
        k = _near(s, arm)
        c = tuple(a + k * (b - a) for a, b in zip(COLOUR[arm], NEAR, strict=True))
        if arm == "u" and s.get("sing_u") == 2:
            c = ALGORITHMIC
        colour = Color(r=c[0], g=c[1], b=c[2], a=1.0)
        for link, length in enumerate(_links(s, arm), start=1):
            pose = Pose(position=Vector3(x=length / 2), orientation=_z(0.0))
            cube = CubePrimitive(pose=pose, size=Vector3(x=length, y=0.018, z=0.018), color=colour)
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=f"arm_{arm}_link{link}",
                    id=f"arm_{arm}_link{link}",
                    frame_locked=True,
                    cubes=[cube],
                )
            )
        pts = list((trail or {}).get(arm, ()))
        if len(pts) > 1:
            grey = Color(r=0.5, g=0.5, b=0.5, a=1.0)
            line = LinePrimitive(
                points=[Point3(x=x, y=y, z=LAYER[arm]) for x, y in pts], thickness=0.002, color=grey
            )
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id="base",
                    id=f"trail_{arm}",
                    frame_locked=True,
                    lines=[line],
                )
            )
    if targets is not None:
        entities.append(
            target_rings(targets["targets"], targets.get("now", ()), targets.get("reached", 0), ts)
        )
    if phantom is not None:
        entities.append(phantom_band(phantom, ts))
    return SceneUpdate(entities=entities)


class Trail:
    """The tips' recent path (base frame), a point every few calls."""

    def __init__(self, points: int = 150, every: int = 1) -> None:
        self.points = {a: deque(maxlen=points) for a in LAYER}
        self.every, self.n = every, 0

    def add(self, s: dict) -> dict[str, deque]:
        self.n += 1
        if self.n % self.every == 0:
            for arm in LAYER:
                x, y = s.get(f"ee_{arm}_x"), s.get(f"ee_{arm}_y")
                if x is not None and y is not None:
                    self.points[arm].append((x, y))
        return self.points
