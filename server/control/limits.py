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

from server.jit import jit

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


Joints4 = tuple[float, float, float, float]
ZERO4 = (0.0, 0.0, 0.0, 0.0)


class LimitParams(NamedTuple):
    """LimitConfig flattened for the compiled tick."""

    dq_max: float
    a: float  # ddq_max, rad/s²
    dv: float  # largest change of a joint command per tick
    dt: float
    lo: Joints4  # position limits of u1 u2 l1 l2, rad
    hi: Joints4


def limit_params(cfg: LimitConfig, dt: float) -> LimitParams:
    (a, b), (c, d), (e, f), (g, h) = cfg.ranges()
    return LimitParams(
        float(cfg.dq_max), float(cfg.ddq_max), float(cfg.ddq_max * dt), float(dt),
        (a, c, e, g), (b, d, f, h),
    )  # fmt: skip


class Shaped(NamedTuple):
    dq: Joints4  # the command to write; also the shaper's state for the next tick
    scale: float  # the factor applied to the desired command (0 when not a pure scaling)
    flags: int


@jit
def stop() -> Shaped:
    """Emergency stop: zero at once, the acceleration limit does not apply."""
    return Shaped(ZERO4, 0.0, 0)


@jit
def shape(p: LimitParams, prev: Joints4, q: Joints4, des: Joints4) -> Shaped:
    """The desired command `des` (u1 u2 l1 l2) made to respect every limit at the
    measured posture `q`, from the previous command `prev`: position, then speed,
    then acceleration."""
    if des == ZERO4:
        return _decelerate(p, prev)
    s, flags = _position_scale(p, q, des)
    # Speed.
    peak = max(abs(des[0]), abs(des[1]), abs(des[2]), abs(des[3]))
    if peak * s > p.dq_max:
        s = p.dq_max / peak
        flags |= LIMIT_SPEED
    return _accelerate(p, prev, q, des, s, flags)


# Plain loops over four floats in the pieces below: they are compiled, and read as
# the arithmetic they do.


@jit
def _decelerate(p: LimitParams, prev: Joints4) -> Shaped:
    """Stopping: decelerate along the previous command, uniformly."""
    peak = max(abs(prev[0]), abs(prev[1]), abs(prev[2]), abs(prev[3]))
    if peak <= p.dv:
        return Shaped(ZERO4, 1.0, 0)
    k = 1.0 - p.dv / peak
    return Shaped((k * prev[0], k * prev[1], k * prev[2], k * prev[3]), 0.0, LIMIT_ACCEL)


@jit
def _allowed(p: LimitParams, dist: float) -> float:
    """The speed from which braking at a·dt a tick stops within `dist`, in discrete
    time: from speed v a tick covers v²/2a + v·dt/2."""
    if dist <= 0.0:
        return 0.0
    a, dt = p.a, p.dt
    return min(a * (math.sqrt(0.25 * dt * dt + 2.0 * dist / a) - 0.5 * dt), dist / dt)


@jit
def _position_scale(p: LimitParams, q: Joints4, des: Joints4) -> tuple[float, int]:
    """A braking curve toward the nearer limit in the direction of motion."""
    s, flags = 1.0, 0
    for i in range(4):
        di = des[i]
        if di == 0.0:
            continue
        allowed = _allowed(p, p.hi[i] - q[i] if di > 0.0 else q[i] - p.lo[i])
        if allowed < abs(di):
            s = min(s, allowed / abs(di))
            flags |= LIMIT_POSITION
    return s, flags


@jit
def _accelerate(
    p: LimitParams, prev: Joints4, q: Joints4, des: Joints4, s: float, flags: int
) -> Shaped:
    """The largest factor s' <= s with |s' des - prev| <= dv per joint; where no
    factor meets it (a new direction), straight toward the target at the rate."""
    dv = p.dv
    d0, d1, d2, d3 = des
    p0, p1, p2, p3 = prev
    if max(abs(s * d0 - p0), abs(s * d1 - p1), abs(s * d2 - p2), abs(s * d3 - p3)) <= dv:
        return _keep_inside(p, q, (s * d0, s * d1, s * d2, s * d3), s, flags)
    flags |= LIMIT_ACCEL
    lo_s, hi_s = 0.0, s
    for i in range(4):
        d, pv = des[i], prev[i]
        if d == 0.0:
            if abs(pv) > dv:
                hi_s = -1.0  # this joint cannot stop in one tick: not a scaling
                break
            continue
        a, b = (pv - dv) / d, (pv + dv) / d
        if a > b:
            a, b = b, a
        if a > lo_s:
            lo_s = a
        if b < hi_s:
            hi_s = b
    if hi_s >= lo_s:
        s = hi_s
        return _keep_inside(p, q, (s * d0, s * d1, s * d2, s * d3), s, flags)
    flags |= LIMIT_DIRECTION
    x0, x1, x2, x3 = s * d0 - p0, s * d1 - p1, s * d2 - p2, s * d3 - p3
    k = dv / max(abs(x0), abs(x1), abs(x2), abs(x3))
    return _keep_inside(p, q, (p0 + k * x0, p1 + k * x1, p2 + k * x2, p3 + k * x3), 0.0, flags)


@jit
def _keep_inside(p: LimitParams, q: Joints4, dq: Joints4, scale: float, flags: int) -> Shaped:
    """A position limit outranks the acceleration limit: never step past a stop."""
    k = 1.0
    for i in range(4):
        nxt = q[i] + dq[i] * p.dt
        if nxt > p.hi[i] and dq[i] > 0.0:
            k = min(k, max(p.hi[i] - q[i], 0.0) / (dq[i] * p.dt))
        elif nxt < p.lo[i] and dq[i] < 0.0:
            k = min(k, max(q[i] - p.lo[i], 0.0) / (-dq[i] * p.dt))
    if k < 1.0:
        scaled = (k * dq[0], k * dq[1], k * dq[2], k * dq[3])
        return Shaped(scaled, scale * k, flags | LIMIT_POSITION)
    return Shaped(dq, scale, flags)
