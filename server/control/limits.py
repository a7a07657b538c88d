"""Joint position, speed and acceleration limits, applied after any controller (SPEC §2.4).

Speed and position limits scale the whole command, all joints of both arms by one
factor: that slows time down along the same path.  Clipping one joint alone would
change the tip direction and break the momentum balance that reactionless motion
relies on.  The acceleration limit also scales the command while that can meet it;
only when the commanded direction jumps (a new stick direction, a release) does it
move the command straight toward the target at the allowed rate, and it says so.
"""

from __future__ import annotations

import math
from typing import Annotated, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

LIMIT_SPEED = 1
LIMIT_ACCEL = 2
LIMIT_POSITION = 4
LIMIT_DIRECTION = 8  # the acceleration limit could not be met by scaling alone

Deg = Annotated[float, Field(ge=-360.0, le=360.0, allow_inf_nan=False)]


class LimitConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    dq_max: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 3.0  # rad/s
    ddq_max: Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)] = 30.0  # rad/s²
    q1_min_deg: Deg = -20.0
    q1_max_deg: Deg = 200.0
    q2_min_deg: Deg = -175.0
    q2_max_deg: Deg = 175.0

    @model_validator(mode="after")
    def _ordered(self) -> LimitConfig:
        if not self.q1_min_deg < self.q1_max_deg:
            raise ValueError("q1_min_deg must be below q1_max_deg")
        if not self.q2_min_deg < self.q2_max_deg:
            raise ValueError("q2_min_deg must be below q2_max_deg")
        return self

    def ranges(self) -> tuple[tuple[float, float], ...]:
        """(lo, hi) in rad for the joints u1 u2 l1 l2."""
        r1 = (math.radians(self.q1_min_deg), math.radians(self.q1_max_deg))
        r2 = (math.radians(self.q2_min_deg), math.radians(self.q2_max_deg))
        return (r1, r2, r1, r2)


class Shaped(NamedTuple):
    dq: tuple[float, float, float, float]
    scale: float  # the factor applied to the desired command (0 when not a pure scaling)
    flags: int


class LimitShaper:
    """Holds the previous command (for the acceleration limit); otherwise pure."""

    def __init__(self, cfg: LimitConfig, dt: float) -> None:
        self.cfg = cfg
        self._dv = cfg.ddq_max * dt  # largest change of a joint command per tick
        self._dt = dt
        self._ranges = cfg.ranges()
        self.prev: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.prev = (0.0, 0.0, 0.0, 0.0)

    def stop(self) -> Shaped:
        """Emergency stop: zero at once, the acceleration limit does not apply."""
        self.prev = (0.0, 0.0, 0.0, 0.0)
        return Shaped(self.prev, 0.0, 0)

    def shape(self, q: tuple[float, ...], des: tuple[float, float, float, float]) -> Shaped:
        """The desired command `des` (u1 u2 l1 l2) made to respect every limit at the
        measured posture `q`: position, then speed, then acceleration."""
        if des == (0.0, 0.0, 0.0, 0.0):
            return self._decelerate()
        s, flags = self._position_scale(q, des)
        # Speed.
        peak = max(abs(des[0]), abs(des[1]), abs(des[2]), abs(des[3]))
        if peak * s > self.cfg.dq_max:
            s = self.cfg.dq_max / peak
            flags |= LIMIT_SPEED
        return self._accelerate(q, des, s, flags)

    # Plain loops over four floats in the pieces below: they run every tick, and
    # generators and zips cost more than the arithmetic here.

    def _decelerate(self) -> Shaped:
        """Stopping: decelerate along the previous command, uniformly."""
        dv, prev = self._dv, self.prev
        peak = max(abs(prev[0]), abs(prev[1]), abs(prev[2]), abs(prev[3]))
        if peak <= dv:
            self.prev = (0.0, 0.0, 0.0, 0.0)
            return Shaped(self.prev, 1.0, 0)
        k = 1.0 - dv / peak
        self.prev = (k * prev[0], k * prev[1], k * prev[2], k * prev[3])
        return Shaped(self.prev, 0.0, LIMIT_ACCEL)

    def _position_scale(self, q: tuple[float, ...], des: tuple[float, ...]) -> tuple[float, int]:
        """A braking curve toward the nearer limit in the direction of motion, in
        discrete time: from speed v, slowing by a·dt a tick covers v²/2a + v·dt/2."""
        ranges, a, dt = self._ranges, self.cfg.ddq_max, self._dt
        s, flags = 1.0, 0
        for i in range(4):
            di = des[i]
            if di == 0.0:
                continue
            lo, hi = ranges[i]
            dist = hi - q[i] if di > 0.0 else q[i] - lo
            if dist > 0.0:
                allowed = min(
                    a * (math.sqrt(0.25 * dt * dt + 2.0 * dist / a) - 0.5 * dt), dist / dt
                )
            else:
                allowed = 0.0
            if allowed < abs(di):
                s = min(s, allowed / abs(di))
                flags |= LIMIT_POSITION
        return s, flags

    def _accelerate(
        self, q: tuple[float, ...], des: tuple[float, float, float, float], s: float, flags: int
    ) -> Shaped:
        """The largest factor s' <= s with |s' des - prev| <= dv per joint; where no
        factor meets it (a new direction), straight toward the target at the rate."""
        dv = self._dv
        d0, d1, d2, d3 = des
        p0, p1, p2, p3 = self.prev
        if max(abs(s * d0 - p0), abs(s * d1 - p1), abs(s * d2 - p2), abs(s * d3 - p3)) <= dv:
            return self._keep_inside(q, (s * d0, s * d1, s * d2, s * d3), s, flags)
        flags |= LIMIT_ACCEL
        lo_s, hi_s = 0.0, s
        for i in range(4):
            d, p = des[i], self.prev[i]
            if d == 0.0:
                if abs(p) > dv:
                    hi_s = -1.0  # this joint cannot stop in one tick: not a scaling
                    break
                continue
            a, b = (p - dv) / d, (p + dv) / d
            if a > b:
                a, b = b, a
            if a > lo_s:
                lo_s = a
            if b < hi_s:
                hi_s = b
        if hi_s >= lo_s:
            s = hi_s
            return self._keep_inside(q, (s * d0, s * d1, s * d2, s * d3), s, flags)
        flags |= LIMIT_DIRECTION
        x0, x1, x2, x3 = s * d0 - p0, s * d1 - p1, s * d2 - p2, s * d3 - p3
        k = dv / max(abs(x0), abs(x1), abs(x2), abs(x3))
        out = (p0 + k * x0, p1 + k * x1, p2 + k * x2, p3 + k * x3)
        return self._keep_inside(q, out, 0.0, flags)

    def _keep_inside(
        self, q: tuple[float, ...], dq: tuple[float, float, float, float], scale: float, flags: int
    ) -> Shaped:
        """A position limit outranks the acceleration limit: never step past a stop."""
        k = 1.0
        for i in range(4):
            lo, hi = self._ranges[i]
            nxt = q[i] + dq[i] * self._dt
            if nxt > hi and dq[i] > 0.0:
                k = min(k, max(hi - q[i], 0.0) / (dq[i] * self._dt))
            elif nxt < lo and dq[i] < 0.0:
                k = min(k, max(q[i] - lo, 0.0) / (-dq[i] * self._dt))
        if k < 1.0:
            dq = (k * dq[0], k * dq[1], k * dq[2], k * dq[3])
            scale *= k
            flags |= LIMIT_POSITION
        self.prev = dq
        return Shaped(dq, scale, flags)
