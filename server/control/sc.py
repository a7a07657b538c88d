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
from typing import Annotated, Literal, NamedTuple, get_args

from pydantic import Field

from server.control.arm import ArmOutput
from server.control.model import ArmKin, adj_mul, sgn
from server.jit import jit
from server.jit.codec import Declared, params_type


class Sizes(NamedTuple):
    """What SC needs of the model's and the stick's scale (SPEC §4.1), one per arm:
    made by `control.config.flatten` from the model (`sizes_of`)."""

    nu_max: float  # the stick's full tip speed (input.speed), m/s: the cap scales with ν/ν_max
    det_zero: float  # |det| below this is exactly 0 (roundoff): 1e-12 of its largest
    stall: float  # |adj(J) u_r| below this: the command lies in the range of a singular J,
    # the method yields no motion ("stalled"), which the console must show


# Relative to the model's scale (its largest |det|, its largest |adj(J) u_r|): the
# stall threshold is 1e-9 m on the shipped 2-link arm (reach 0.2 m), as it was absolute.
DET_ZERO_REL, STALL_REL = 1e-12, 5e-9


BMode = Literal["constant", "tracking"]
TRACKING = get_args(BMode).index("tracking")  # how compiled code knows b_mode


class SCConfig(Declared):
    b_mode: BMode = "constant"
    # constant mode: b = b0 ν, so the tip speed is b0 ν |det J|; with b0 = 100 m^-2 the
    # tip speed equals the command at θ2 = 90° (det J = 0.01 m²).
    b0: Annotated[float, Field(gt=0.0, le=1e4, allow_inf_nan=False)] = 100.0
    # tracking mode: joint-speed cap near singularities, rad/s.
    dq_cap: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 3.0


SCParams = params_type(SCConfig)


class SCState(NamedTuple):
    sigma: int = 1
    engaged: bool = False  # a command is in progress: the latch window is open


@jit
def sc_sign(latch: bool, state: SCState, s_det: int) -> int:
    """σ for a command in progress: held while latched, else sgn(det) (sgn 0 keeps it)."""
    if latch and state.engaged:
        return state.sigma
    return s_det if s_det != 0 else state.sigma


@jit
def sc_gain(
    tracking: bool,
    b0: float,
    dq_cap: float,
    nu: float,
    nu_max: float,
    det: float,
    amax: float,
    stalled: bool,
) -> float:
    """b: b0 ν (constant), or ν/|det| so the tip speed is the command, capped so that no
    joint exceeds dq_cap·ν/ν_max (tracking: a 1 % push at a singularity gives at most 1 %
    of dq_cap).  One scalar: the direction is never altered."""
    if not tracking:
        return b0 * nu
    cap = dq_cap * min(nu / nu_max, 1.0) / amax if not stalled else 0.0
    return min(nu / abs(det), cap) if det != 0.0 else cap


@jit
def exact_zero(det: float, det_zero: float) -> float:
    """det, or exactly 0 below roundoff for the model's units: σ at the stretched home
    is +1 however the posture was reached."""
    return det if abs(det) >= det_zero else 0.0


@jit
def sc_released(det: float, sz: Sizes, state: SCState) -> tuple[ArmOutput, SCState]:
    """No command: the latch opens and σ follows the posture again (sgn 0 keeps it)."""
    s_det = sgn(exact_zero(det, sz.det_zero))
    sigma = s_det if s_det != 0 else state.sigma
    return ArmOutput(0.0, 0.0, det, sigma, False, False, False), SCState(sigma, False)


@jit
def sc_factor(
    p: SCParams, sz: Sizes, latch: bool, state: SCState, det: float, nu: float, amax: float
) -> tuple[float, int, bool, bool, SCState]:
    """The SC law's scalar for a command in progress, for any arm: θ̇ = k · adj(J) u_r
    with k = σ b.  `det` is the arm's det J (det J_e for a 3-link arm), `amax` the
    largest |adj(J) u_r| entry.  (k, σ, mismatch, stalled, the new state)."""
    det = exact_zero(det, sz.det_zero)
    s_det = sgn(det)
    sigma = sc_sign(latch, state, s_det)
    stalled = amax < sz.stall
    k = sigma * sc_gain(p.b_mode == TRACKING, p.b0, p.dq_cap, nu, sz.nu_max, det, amax, stalled)
    mismatch = s_det != 0 and sigma != s_det
    return k, sigma, mismatch, stalled, SCState(sigma, True)


@jit
def sc_step(
    p: SCParams, sz: Sizes, latch: bool, state: SCState, kin: ArmKin, vx: float, vy: float
) -> tuple[ArmOutput, SCState]:
    """One tick of SC for one arm: measured posture `kin`, tip-velocity command (m/s)."""
    nu = math.hypot(vx, vy)
    if nu == 0.0:  # interrupted
        return sc_released(kin.det, sz, state)
    a1, a2 = adj_mul(kin, vx / nu, vy / nu)
    k, sigma, mismatch, stalled, state = sc_factor(
        p, sz, latch, state, kin.det, nu, max(abs(a1), abs(a2))
    )
    return ArmOutput(k * a1, k * a2, kin.det, sigma, latch, mismatch, stalled), state
