"""Baseline: damped least squares with variable damping (SPEC §4.1).

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ v,   λ² = λ_max² (1 − (w/w0)²) for w < w0, else 0,

with w = |det J| the manipulability of the square 2x2 J (Nakamura & Hanafusa's
variable damping).  Near a singularity it slows down and deviates from the
commanded direction instead of blowing up.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from server.control.arm import ArmOutput
from server.control.model import ArmKin, sgn
from server.jit import jit
from server.jit.codec import Declared, params_type


class DLSConfig(Declared):
    # Damping starts below w0 = l1 l2 sin(15°) and reaches λ_max at the singularity.
    w0: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 2.6e-3
    lambda_max: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.03


DLSParams = params_type(DLSConfig)


@jit
def dls_step(p: DLSParams, kin: ArmKin, vx: float, vy: float) -> ArmOutput:
    s = sgn(kin.det)
    sigma = s if s != 0 else 1
    if vx == 0.0 and vy == 0.0:
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, False)
    w = abs(kin.det)
    lam2 = p.lambda_max**2 * (1.0 - (w / p.w0) ** 2) if w < p.w0 else 0.0
    # A = J Jᵀ + λ² I (symmetric 2x2), solve A y = v, then dq = Jᵀ y.
    a11 = kin.j11 * kin.j11 + kin.j12 * kin.j12 + lam2
    a12 = kin.j11 * kin.j21 + kin.j12 * kin.j22
    a22 = kin.j21 * kin.j21 + kin.j22 * kin.j22 + lam2
    det_a = a11 * a22 - a12 * a12
    if det_a <= 0.0:  # only when J is singular and λ = 0: cannot happen with w0 > 0
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, True)
    y1 = (a22 * vx - a12 * vy) / det_a
    y2 = (-a12 * vx + a11 * vy) / det_a
    dq1 = kin.j11 * y1 + kin.j21 * y2
    dq2 = kin.j12 * y1 + kin.j22 * y2
    stalled = abs(dq1) + abs(dq2) < 1e-9
    return ArmOutput(dq1, dq2, kin.det, sigma, False, False, stalled)
