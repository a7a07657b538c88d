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
def damped_solve(
    w: float,
    w0: float,
    lambda_max: float,
    jj11: float,
    jj12: float,
    jj22: float,
    vx: float,
    vy: float,
) -> tuple[float, float, bool]:
    """y = (J Jᵀ + λ² I)⁻¹ v for a 2-row J of any width (J Jᵀ given: jj11 jj12 jj22),
    with the variable damping λ² = λ_max² (1 − (w/w0)²) below the manipulability w0;
    then θ̇ = Jᵀ y.  (y1, y2, solvable)."""
    lam2 = lambda_max**2 * (1.0 - (w / w0) ** 2) if w < w0 else 0.0
    a11, a22 = jj11 + lam2, jj22 + lam2
    det_a = a11 * a22 - jj12 * jj12
    if det_a <= 0.0:  # only when J is singular and λ = 0: cannot happen with w0 > 0
        return 0.0, 0.0, False
    return (a22 * vx - jj12 * vy) / det_a, (-jj12 * vx + a11 * vy) / det_a, True


@jit
def dls_step(p: DLSParams, kin: ArmKin, vx: float, vy: float) -> ArmOutput:
    s = sgn(kin.det)
    sigma = s if s != 0 else 1
    if vx == 0.0 and vy == 0.0:
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, False)
    y1, y2, ok = damped_solve(
        abs(kin.det),
        p.w0,
        p.lambda_max,
        kin.j11 * kin.j11 + kin.j12 * kin.j12,
        kin.j11 * kin.j21 + kin.j12 * kin.j22,
        kin.j21 * kin.j21 + kin.j22 * kin.j22,
        vx,
        vy,
    )
    if not ok:
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, True)
    dq1 = kin.j11 * y1 + kin.j21 * y2
    dq2 = kin.j12 * y1 + kin.j22 * y2
    stalled = abs(dq1) + abs(dq2) < 1e-9
    return ArmOutput(dq1, dq2, kin.det, sigma, False, False, stalled)
