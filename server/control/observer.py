"""Base-state observer from the strain gauge (for the paper's acceleration law).

A Luenberger observer on the exact base equation (SPEC §2.3) in momentum form:
with P = H_b ẋ_b + L (L = Σ H_bm θ̇ from the measured joint motion),

    ẋ_b = (P − L) / H_b,      Ṗ = −D_b ẋ_b − K_b x_b,

corrected by the measured deflection.  No numerical derivative of a noisy signal
is taken: ẋ_b comes out of the model, and the observer's bandwidth (ω_o) sets
how much gauge noise gets through.
"""

from __future__ import annotations

from typing import Annotated, NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from server.control.model import PlantParams
from server.jit import jit


class ObserverConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    omega: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] = 60.0  # rad/s
    zeta: Annotated[float, Field(gt=0.0, le=2.0, allow_inf_nan=False)] = 0.7


class ObserverParams(NamedTuple):
    l1: float  # output-injection gains
    l2: float
    H: float
    D: float
    K: float
    dt: float


class ObserverState(NamedTuple):
    x: float = 0.0
    p: float = 0.0  # momentum H_b ẋ_b + L
    v: float = 0.0
    fresh: bool = True  # the next update starts settled on its measurement


def observer_params(cfg: ObserverConfig, plant: PlantParams, dt: float) -> ObserverParams:
    H, D, K = plant.H_b, plant.D_b, plant.K_b
    # Error dynamics s² + (l1 + D/H) s + (l1 D/H + (K + l2)/H) = s² + 2ζω s + ω².
    l1 = 2.0 * cfg.zeta * cfg.omega - D / H
    l2 = H * (cfg.omega**2 - l1 * D / H) - K
    return ObserverParams(float(l1), float(l2), float(H), float(D), float(K), float(dt))


@jit
def observer_update(
    p: ObserverParams, s: ObserverState, defl: float, coupling: float
) -> ObserverState:
    """One tick: measured deflection (m) and coupling momentum L (kg m/s) in; the
    new estimate (x_b in `.x`, ẋ_b in `.v`) out."""
    if s.fresh:  # start at the measured deflection, base at rest
        return ObserverState(defl, coupling, 0.0, False)
    v = (s.p - coupling) / p.H
    e = defl - s.x
    x = s.x + p.dt * (v + p.l1 * e)
    mom = s.p + p.dt * (-p.D * v - p.K * x + p.l2 * e)
    return ObserverState(x, mom, (mom - coupling) / p.H, False)
