"""Reset to home through the control loop (SPEC §10): the arms travel home along a
straight line in joint space at a limited speed, on either plant (a real arm cannot
jump), then the controllers start afresh.

One scale for all joints, as the limit shaper does: every joint arrives at the same
moment and the path stays the straight line, whatever the distances.  The lower arm
damps the base all the way (control/controller.py), and the arms are home only once
the base has been quiet for a while: a homing never leaves the beam ringing.  The command
is e·min(k, v_max / max|e|): the speed limit far away, a first-order approach (gain
k, well below the 25 Hz servos) near home, so it settles without overshoot.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

from server.control.limits import ZERO, Joints
from server.jit import jit
from server.jit.codec import Declared, params_type


class HomingConfig(Declared):
    speed: Annotated[float, Field(gt=0.0, le=3.0, allow_inf_nan=False)] = 0.5  # rad/s, peak
    gain: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 2.0  # 1/s near home
    tolerance: Annotated[float, Field(gt=0.0, le=0.1, allow_inf_nan=False)] = 1e-3  # rad
    # The base is damped before the arms are reported home (SPEC §10): all the way the
    # lower arm damps it (the momentum law), and home is home once the base estimate has
    # stayed within `quiet` for `quiet_s` (0: no damping, home on arrival).
    quiet: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] = 1.5e-5  # m
    quiet_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.5


HomingParams = params_type(HomingConfig)


@jit
def home_command(
    p: HomingParams, home: Joints, q: Joints, breakaway: Joints
) -> tuple[Joints, float]:
    """(the joint-velocity command toward home, the largest joint error max|home − q|);
    zero command once every joint is within the tolerance.  A joint not yet within it
    is given, on top, the command its drive needs to break its friction (`breakaway`,
    the model's frictionloss / kv): without it the first-order approach ends where
    gain·e falls below that, short of home, and the homing never ends."""
    e = (home[0] - q[0], home[1] - q[1], home[2] - q[2], home[3] - q[3], home[4] - q[4])
    e_max = 0.0
    for v in e:
        e_max = max(e_max, abs(v))
    if e_max < p.tolerance:
        return ZERO, e_max
    k = min(p.gain, p.speed / e_max)
    return (
        _push(k, e[0], breakaway[0], p),
        _push(k, e[1], breakaway[1], p),
        _push(k, e[2], breakaway[2], p),
        _push(k, e[3], breakaway[3], p),
        _push(k, e[4], breakaway[4], p),
    ), e_max


@jit
def _push(k: float, e: float, breakaway: float, p: HomingParams) -> float:
    if abs(e) < p.tolerance or breakaway == 0.0:
        return k * e
    v = k * e + math.copysign(breakaway, e)
    return max(-p.speed, min(p.speed, v))  # (the speed limit holds)
