"""What every per-arm controller returns, whatever its method (SC, DLS, inverse J)."""

from __future__ import annotations

from typing import NamedTuple


class ArmOutput(NamedTuple):
    dq1: float  # desired joint velocities before the limit shaper, rad/s
    dq2: float
    det: float  # det J at the measured posture
    sigma: int  # the sign in use (±1); baselines report sgn(det J), +1 at det J = 0
    latched: bool  # SC: the sign is being held for the current command
    mismatch: bool  # SC: latched sign differs from sgn(det J): tip moves against the command
    stalled: bool  # commanded, but the method yields no joint motion here
