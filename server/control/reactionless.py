"""Reactionless motion in the reaction null space of H_bm (SPEC §4.2).

An arm's coupling momentum is L = H_bm θ̇ (H_bm a 1x2 row here: the base only
translates along x).  Motion with L = 0 from rest exerts no force on the base.
"""

from __future__ import annotations

from typing import Annotated, NamedTuple

from pydantic import Field

from server.control.model import HOME, ArmKin
from server.jit import jit
from server.jit.codec import Declared, params_type

Finite = Annotated[float, Field(allow_inf_nan=False)]


class RNSConfig(Declared):
    # Below this |H_bm| (kg m) the pseudo-inverse is damped: the arm lies along x
    # (stretched or folded) and can no longer produce x-momentum.  Home: 0.054.
    h_min: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.01
    # Compensating arm's drift back to its home posture, in its own null space (1/s).
    home_gain: Annotated[float, Field(ge=0.0, le=20.0, allow_inf_nan=False)] = 0.5
    home: tuple[Finite, Finite] = HOME


RNSParams = params_type(RNSConfig)


class Pinv(NamedTuple):
    p1: float  # H_bm⁺ = H_bmᵀ / (|H_bm|² + λ²)
    p2: float
    singular: bool  # |H_bm| below h_min: damped, the arm cannot do its full share


@jit
def pinv_row(kin: ArmKin, h_min: float) -> Pinv:
    """Damped right pseudo-inverse of the 1x2 row H_bm (variable damping near zero)."""
    n2 = kin.hbm1 * kin.hbm1 + kin.hbm2 * kin.hbm2
    lam2 = h_min * h_min - n2 if n2 < h_min * h_min else 0.0
    d = n2 + lam2
    return Pinv(kin.hbm1 / d, kin.hbm2 / d, lam2 > 0.0)


@jit
def project_rns(kin: ArmKin, dq1: float, dq2: float) -> tuple[float, float]:
    """(I − H_bm⁺ H_bm) θ̇: the part of a motion that does not push the base."""
    h1, h2 = kin.hbm1, kin.hbm2
    n2 = h1 * h1 + h2 * h2
    if n2 == 0.0:
        return dq1, dq2  # no coupling at all: every motion is reactionless
    k = (h1 * dq1 + h2 * dq2) / n2
    return dq1 - k * h1, dq2 - k * h2


@jit
def compensate(
    p: RNSParams, kin: ArmKin, q1: float, q2: float, momentum: float, drift: bool
) -> tuple[float, float, bool]:
    """Joint velocities that cancel `momentum` (another arm's L), minimum-norm, plus
    (if `drift`) null-space motion toward home.  Returns (dq1, dq2, algorithmic
    singularity)."""
    pinv = pinv_row(kin, p.h_min)
    d1, d2 = -pinv.p1 * momentum, -pinv.p2 * momentum
    if drift and p.home_gain > 0.0:
        n1, n2 = project_rns(kin, p.home_gain * (p.home[0] - q1), p.home_gain * (p.home[1] - q2))
        d1, d2 = d1 + n1, d2 + n2
    return d1, d2, pinv.singular
