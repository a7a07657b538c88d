"""Base-state observer from the strain gauge (for the paper's acceleration law).

A Luenberger observer on the exact base equation (SPEC §2.3) in momentum form:
with P = H_b ẋ_b + L (L = Σ H_bm θ̇ from the measured joint motion),

    ẋ_b = (P − L) / H_b,      Ṗ = −D_b ẋ_b − K_b x_b,

corrected by the measured deflection.  No numerical derivative of a noisy signal
is taken: ẋ_b comes out of the model, and the observer's bandwidth (ω_o) sets
how much gauge noise gets through.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from server.control.model import PlantParams


class ObserverConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    omega: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] = 60.0  # rad/s
    zeta: Annotated[float, Field(gt=0.0, le=2.0, allow_inf_nan=False)] = 0.7


class BaseObserver:
    def __init__(self, cfg: ObserverConfig, plant: PlantParams, dt: float) -> None:
        H, D, K = plant.H_b, plant.D_b, plant.K_b
        # Error dynamics s² + (l1 + D/H) s + (l1 D/H + (K + l2)/H) = s² + 2ζω s + ω².
        self._l1 = 2.0 * cfg.zeta * cfg.omega - D / H
        self._l2 = H * (cfg.omega**2 - self._l1 * D / H) - K
        self._H, self._D, self._K, self._dt = H, D, K, dt
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next update starts settled on its measurement."""
        self.x = self.p = self.v = 0.0
        self._fresh = True

    def update(self, defl: float, coupling: float) -> tuple[float, float]:
        """One tick: measured deflection (m) and coupling momentum L (kg m/s).
        Returns the estimates (x_b, ẋ_b)."""
        dt, H = self._dt, self._H
        if self._fresh:  # start at the measured deflection, base at rest
            self._fresh = False
            self.x, self.p, self.v = defl, coupling, 0.0
            return self.x, self.v
        v = (self.p - coupling) / H
        e = defl - self.x
        self.x += dt * (v + self._l1 * e)
        self.p += dt * (-self._D * v - self._K * self.x + self._l2 * e)
        self.v = (self.p - coupling) / H
        return self.x, self.v
