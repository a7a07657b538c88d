"""Singularity-consistent resolved-rate control with the sign latch (SPEC §4.1).

    dq = σ · b · adj(J) · u_r

Since J adj(J) = det(J) I, the tip moves exactly along σ·sgn(det J)·u_r at speed
b |det J|, and the joint speeds stay finite through a singularity.

The sign σ = sgn(det J) is taken when a command starts and held ("latched") until
the command is interrupted (stick in the deadzone or deadman released): otherwise
the arm chatters at the singularity.  sgn(0) keeps the previous σ (initially +1),
or the arm could never leave the stretched home posture.  While no command is in
progress σ follows sgn(det J), so `mismatch` is exactly "σ ≠ sgn(det J)".
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from server.control.arm import ArmOutput
from server.control.model import ArmKin, adj_mul, sgn
from server.jit import jit

# |adj(J) u| below this (m) means the command lies in the range of a singular J:
# the method yields no motion ("stalled"), which the console must show.
STALL_EPS = 1e-9


class SCParams(NamedTuple):
    """SCConfig flattened for the compiled tick."""

    tracking: bool
    b0: float
    dq_cap: float


class SCConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    b_mode: Literal["constant", "tracking"] = "constant"
    # constant mode: b = b0 ν, so the tip speed is b0 ν |det J|; with b0 = 100 m^-2 the
    # tip speed equals the command at θ2 = 90° (det J = 0.01 m²).
    b0: Annotated[float, Field(gt=0.0, le=1e4, allow_inf_nan=False)] = 100.0
    # tracking mode: joint-speed cap near singularities, rad/s.
    dq_cap: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 3.0

    def params(self) -> SCParams:
        return SCParams(self.b_mode == "tracking", float(self.b0), float(self.dq_cap))


class SCState(NamedTuple):
    sigma: int = 1
    engaged: bool = False  # a command is in progress: the latch window is open


@jit
def sc_step(
    p: SCParams, latch: bool, state: SCState, kin: ArmKin, vx: float, vy: float
) -> tuple[ArmOutput, SCState]:
    """One tick of SC for one arm: measured posture `kin`, tip-velocity command (m/s)."""
    s_det = sgn(kin.det)
    nu = math.hypot(vx, vy)
    if nu == 0.0:
        # Interrupted: the latch opens and σ follows the posture again.
        sigma = s_det if s_det != 0 else state.sigma
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, False), SCState(sigma, False)

    if latch and state.engaged:
        sigma = state.sigma
    else:
        sigma = s_det if s_det != 0 else state.sigma
    a1, a2 = adj_mul(kin, vx / nu, vy / nu)
    amax = max(abs(a1), abs(a2))
    stalled = amax < STALL_EPS
    if not p.tracking:
        b = p.b0 * nu
    else:
        # Tip speed b|det J| = ν away from singularities; near them the cap bounds
        # every joint speed.  b is one scalar, so the direction is never altered.
        cap = p.dq_cap / amax if not stalled else 0.0
        b = min(nu / abs(kin.det), cap) if kin.det != 0.0 else cap
    k = sigma * b
    mismatch = s_det != 0 and sigma != s_det
    return ArmOutput(k * a1, k * a2, kin.det, sigma, latch, mismatch, stalled), SCState(sigma, True)
