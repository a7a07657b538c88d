"""Baseline: plain inverse Jacobian with per-joint speed clamping (SPEC §4.1).

Shown to the operator so the value of SC is visible: near a singularity J⁻¹v
blows up, the clamp saturates the joints one by one and the tip direction is lost;
exactly at one, J has no inverse and the arm stalls.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from server.control.arm import ArmOutput
from server.control.model import ArmKin, adj_mul, sgn
from server.jit import jit
from server.jit.codec import Declared, params_type

SINGULAR_DET = 1e-12  # m²: below this J is treated as having no inverse


class JInvConfig(Declared):
    dq_clamp: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 3.0


JInvParams = params_type(JInvConfig)


@jit
def jinv_step(p: JInvParams, kin: ArmKin, vx: float, vy: float) -> ArmOutput:
    s = sgn(kin.det)
    sigma = s if s != 0 else 1
    if vx == 0.0 and vy == 0.0:
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, False)
    if abs(kin.det) < SINGULAR_DET:
        return ArmOutput(0.0, 0.0, kin.det, sigma, False, False, True)
    a1, a2 = adj_mul(kin, vx, vy)
    c = p.dq_clamp
    dq1 = min(max(a1 / kin.det, -c), c)
    dq2 = min(max(a2 / kin.det, -c), c)
    return ArmOutput(dq1, dq2, kin.det, sigma, False, False, False)
