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
from typing import Annotated, Any, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.jit import jit, on_numba

LIMIT_SPEED = 1
LIMIT_ACCEL = 2
LIMIT_POSITION = 4
LIMIT_DIRECTION = 8  # the acceleration limit could not be met by scaling alone
LIMIT_NONFINITE = 16  # a NaN or ±∞ command: refused, the arms stopped (SPEC §10)
# each flag in words, as the page and the event log name it
LIMIT_NAMES = {
    LIMIT_SPEED: "speed",
    LIMIT_ACCEL: "acceleration",
    LIMIT_POSITION: "position",
    LIMIT_DIRECTION: "direction",
    LIMIT_NONFINITE: "non-finite command",
}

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
        """(lo, hi) in rad for the joint slots u1 u2 u3 l1 l2 (joint 3, relative to
        link 2 like joint 2, has joint 2's range)."""
        r1 = (math.radians(self.q1_min_deg), math.radians(self.q1_max_deg))
        r2 = (math.radians(self.q2_min_deg), math.radians(self.q2_max_deg))
        return (r1, r2, r2, r1, r2)


# The compiled tick's joint slots u1 u2 u3 l1 l2 (signals.JOINT_SLOTS); a 2-link upper
# arm leaves u3 at 0, which no limit ever scales.
Joints = tuple[float, float, float, float, float]
ZERO = (0.0, 0.0, 0.0, 0.0, 0.0)
N_SLOTS = 5


def as_slots(q):
    """A plant's joints (u1 u2 [u3] l1 l2, as its model has them) as the joint slots."""
    return tuple(q) if len(q) == 5 else (q[0], q[1], 0.0, q[2], q[3])


@on_numba
def _compiled_as_slots(numba: Any) -> None:
    from numba.extending import overload

    @overload(as_slots)
    def _as_slots(q):
        # The tuple's length is part of its type: one specialisation per model.
        if isinstance(q, numba.types.BaseTuple) and len(q) == 5:
            return lambda q: q
        return lambda q: (q[0], q[1], 0.0, q[2], q[3])


class LimitParams(NamedTuple):
    """LimitConfig flattened for the compiled tick."""

    dq_max: float
    a: float  # ddq_max, rad/s²
    dv: float  # largest change of a joint command per tick
    dt: float
    lo: Joints  # position limits of the joint slots, rad
    hi: Joints


def limit_params(cfg: LimitConfig, dt: float) -> LimitParams:
    r = cfg.ranges()
    return LimitParams(
        float(cfg.dq_max),
        float(cfg.ddq_max),
        float(cfg.ddq_max * dt),
        float(dt),
        tuple(lo for lo, _ in r),
        tuple(hi for _, hi in r),
    )


class Shaped(NamedTuple):
    dq: Joints  # the command to write; also the shaper's state for the next tick
    scale: float  # the factor applied to the desired command (0 when not a pure scaling)
    flags: int


@jit
def stop() -> Shaped:
    """Emergency stop: zero at once, the acceleration limit does not apply."""
    return Shaped(ZERO, 0.0, 0)


@jit
def shape(p: LimitParams, prev: Joints, q: Joints, des: Joints) -> Shaped:
    """The desired command `des` made to respect every limit at the measured posture
    `q`, from the previous command `prev`: position, then speed, then acceleration."""
    if des == ZERO:
        return _decelerate(p, prev)
    s, flags = _position_scale(p, q, des)
    # Speed.
    peak = _peak(des)
    if peak * s > p.dq_max:
        s = p.dq_max / peak
        flags |= LIMIT_SPEED
    return _accelerate(p, prev, q, des, s, flags)


# Plain loops over the joint slots in the pieces below: they are compiled, and read
# as the arithmetic they do.


@jit
def _peak(d: Joints) -> float:
    m = 0.0
    for v in d:
        m = max(m, abs(v))
    return m


@jit
def _scaled(k: float, d: Joints) -> Joints:
    return (k * d[0], k * d[1], k * d[2], k * d[3], k * d[4])


@jit
def _axpy(k: float, x: Joints, y: Joints) -> Joints:
    """k x + y."""
    return (k * x[0] + y[0], k * x[1] + y[1], k * x[2] + y[2], k * x[3] + y[3], k * x[4] + y[4])


@jit
def _decelerate(p: LimitParams, prev: Joints) -> Shaped:
    """Stopping: decelerate along the previous command, uniformly."""
    peak = _peak(prev)
    if peak <= p.dv:
        return Shaped(ZERO, 1.0, 0)
    return Shaped(_scaled(1.0 - p.dv / peak, prev), 0.0, LIMIT_ACCEL)


@jit
def _allowed(p: LimitParams, dist: float) -> float:
    """The speed from which braking at a·dt a tick stops within `dist`, in discrete
    time: from speed v a tick covers v²/2a + v·dt/2."""
    if dist <= 0.0:
        return 0.0
    a, dt = p.a, p.dt
    return min(a * (math.sqrt(0.25 * dt * dt + 2.0 * dist / a) - 0.5 * dt), dist / dt)


@jit
def _position_scale(p: LimitParams, q: Joints, des: Joints) -> tuple[float, int]:
    """A braking curve toward the nearer limit in the direction of motion."""
    s, flags = 1.0, 0
    for i in range(N_SLOTS):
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
    p: LimitParams, prev: Joints, q: Joints, des: Joints, s: float, flags: int
) -> Shaped:
    """The largest factor s' <= s with |s' des - prev| <= dv per joint; where no
    factor meets it (a new direction), straight toward the target at the rate."""
    dv = p.dv
    minus_prev = _scaled(-1.0, prev)
    if _peak(_axpy(s, des, minus_prev)) <= dv:
        return _keep_inside(p, q, _scaled(s, des), s, flags)
    flags |= LIMIT_ACCEL
    lo_s, hi_s = 0.0, s
    for i in range(N_SLOTS):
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
        return _keep_inside(p, q, _scaled(hi_s, des), hi_s, flags)
    flags |= LIMIT_DIRECTION
    x = _axpy(s, des, minus_prev)
    return _keep_inside(p, q, _axpy(dv / _peak(x), x, prev), 0.0, flags)


@jit
def _keep_inside(p: LimitParams, q: Joints, dq: Joints, scale: float, flags: int) -> Shaped:
    """A position limit outranks the acceleration limit: never step past a stop."""
    k = 1.0
    for i in range(N_SLOTS):
        nxt = q[i] + dq[i] * p.dt
        if nxt > p.hi[i] and dq[i] > 0.0:
            k = min(k, max(p.hi[i] - q[i], 0.0) / (dq[i] * p.dt))
        elif nxt < p.lo[i] and dq[i] < 0.0:
            k = min(k, max(q[i] - p.lo[i], 0.0) / (-dq[i] * p.dt))
    if k < 1.0:
        return Shaped(_scaled(k, dq), scale * k, flags | LIMIT_POSITION)
    return Shaped(dq, scale, flags)
