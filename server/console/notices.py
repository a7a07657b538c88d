"""The console's event log (what the operator's event panel shows): the events the
recording holds, each with a sentence for a person, numbered so a page asks only
for what is new (GET /api/events?after=N).

Some come from requests (e-stop, reset, modes, lease); the others are read off the
loop's state at the telemetry rate by `StateWatch`: a sign re-take, a stall at a
singularity, a limit (naming the joint), stale input while a page drives.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel

from server.control.limits import LIMIT_ACCEL, LIMIT_POSITION, LIMIT_SPEED, LimitConfig
from server.signals import JOINT_SLOTS

Level = Literal["info", "warn", "bad"]
KEEP = 500


class Notice(BaseModel):
    seq: int
    t_wall: float
    kind: str  # the recording's event type
    level: Level
    text: str


class Notices:
    def __init__(self) -> None:
        self._items: deque[Notice] = deque(maxlen=KEEP)
        self._seq = itertools.count(1)
        self.last = 0

    def add(self, kind: str, text: str, level: Level = "info") -> Notice:
        n = Notice(seq=next(self._seq), t_wall=time.time(), kind=kind, level=level, text=text)
        self._items.append(n)
        self.last = n.seq
        return n

    def after(self, seq: int, most: int = 200) -> list[Notice]:
        return [n for n in self._items if n.seq > seq][-most:]


Emit = Callable[..., None]  # (kind, text, level, **data)
WATCHED = (
    "sigma_u",
    "sigma_l",
    "stall_u",
    "stall_l",
    "limit_flags",
    "mismatch_u",
    "mismatch_l",
    "latch_u",
    "latch_l",
)


class StateWatch:
    """Edges in the loop's state, told once each (the telemetry beat samples them)."""

    def __init__(self, emit: Emit) -> None:
        self.emit = emit
        self.prev: dict[str, Any] | None = None

    def see(
        self, state: dict[str, Any], status: dict[str, Any], driving: bool, limits: LimitConfig
    ) -> None:
        p, s = self.prev, state
        self.prev = {k: s.get(k) for k in WATCHED}
        self.prev["stale"] = status.get("stale")
        if p is None:
            return
        for arm, name in (("u", "upper"), ("l", "lower")):
            # (an arm held at a singular posture flips σ with the noise: only a driven
            # or latched arm's re-take is news)
            driven = bool(s.get(f"cmd_{arm}_x") or s.get(f"cmd_{arm}_y") or p[f"latch_{arm}"])
            if (
                driven
                and p[f"sigma_{arm}"] is not None
                and s.get(f"sigma_{arm}") != p[f"sigma_{arm}"]
            ):
                self.emit(
                    "retake",
                    f"{name} arm: sign taken again (σ = {s[f'sigma_{arm}']:+.0f})",
                    "info",
                    arm=arm,
                    sigma=s[f"sigma_{arm}"],
                )
            if s.get(f"stall_{arm}") and not p[f"stall_{arm}"]:
                self.emit(
                    "stall",
                    f"{name} arm stalled at a singularity: push another way",
                    "warn",
                    arm=arm,
                )
            if s.get(f"mismatch_{arm}") and not p[f"mismatch_{arm}"]:
                self.emit(
                    "mismatch",
                    f"{name} arm: the latched sign is against sgn det J (the "
                    "tip moves against the stick; let go to take it again)",
                    "warn",
                    arm=arm,
                )
        flags, before = int(s.get("limit_flags") or 0), int(p["limit_flags"] or 0)
        new = flags & ~before & (LIMIT_POSITION | LIMIT_SPEED)  # (acceleration: every start)
        if new:
            self.emit("limit", limit_text(new, s, limits), "warn", flags=flags)
        if driving and status.get("stale") and not p["stale"]:
            self.emit(
                "input_stall",
                "input stalled: no fresh input from the driving page; the arms stopped",
                "warn",
            )


def limit_text(flags: int, s: dict[str, Any], limits: LimitConfig) -> str:
    """Which limit acted and on which joint (the one nearest its stop, or the fastest)."""
    parts = []
    if flags & LIMIT_POSITION:
        ranges = limits.ranges()
        near, gap = "", math.inf
        for j, (lo, hi) in zip(JOINT_SLOTS, ranges, strict=True):  # (u3: absent on 2 links)
            q = s.get(f"q_{j}")
            if q is None:
                continue
            d = min(q - lo, hi - q)
            if d < gap:
                near, gap, side = j, d, ("lower" if q - lo < hi - q else "upper")
        if near:
            parts.append(
                f"joint {near} at its {side} position limit ({math.degrees(s[f'q_{near}']):.1f}°)"
            )
    fast = max(JOINT_SLOTS, key=lambda j: abs(s.get(f"dq_cmd_{j}") or 0.0))
    if flags & LIMIT_SPEED:
        parts.append(f"speed limit {limits.dq_max:g} rad/s (fastest joint {fast})")
    if flags & LIMIT_ACCEL and not parts:
        parts.append(f"acceleration limit {limits.ddq_max:g} rad/s² (joint {fast})")
    scale = s.get("limit_scale")
    tail = f"; the whole command scaled ×{scale:.2f}" if isinstance(scale, float) else ""
    return "limit: " + ", ".join(parts) + tail
