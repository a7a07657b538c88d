"""Vibration suppression with an arm (SPEC §4.3).

Setting the arm's coupling momentum to H_bm θ̇ = H_b G_b x_b turns the base row
into H_b ẍ_b + (D_b + H_b G_b) ẋ_b + K_b x_b = 0: G_b adds damping, and
G_b ≈ 2 ω_n − D_b/H_b ≈ 21.8 1/s is critical.

- `momentum` (default): θ̇ = H_bm⁺ H_b G_b x_b, with x_b the observer's estimate
  from the strain gauge (server/control/observer.py: less noise than the raw
  gauge, no lag).  The arm stops when the base is quiet.
- `paper` (eq. 6): θ̈ = H_bm⁺ H_b G_b ẋ_b, integrated to a velocity command, from
  the observer's ẋ_b.  Engaged on an already deflected base, it ends with the arm
  drifting at θ̇ = −H_bm⁺ H_b G_b x_b(engage): offered to show exactly that.

Both ramp the gain in over `ramp_s` when engaged: a step in L would be an
impulse on the base.  The estimated deflection passes a soft deadband of about
its noise, so that noise does not keep the arm jittering at rest.
"""

from __future__ import annotations

from typing import Annotated, Literal, NamedTuple, get_args

from pydantic import Field

from server.control.reactionless import Pinv
from server.jit import jit
from server.jit.codec import Declared, params_type

Law = Literal["momentum", "paper"]
PAPER = get_args(Law).index("paper")  # how compiled code knows the law


class VSConfig(Declared):
    law: Law = "momentum"
    # G_b, 1/s; None: critical damping of this model's base, 2 √(K_b/H_b) − D_b/H_b
    # (21.3 on `trep`, 20.1 on `redundant`)
    gain: Annotated[float, Field(ge=0.0, le=200.0, allow_inf_nan=False)] | None = None
    ramp_s: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.1
    # About the noise left on the observer's x_b estimate (the raw gauge: σ 4.6 µm
    # after its filter, 4.9 µm ADC steps): below it the arm would chase noise.
    deadband: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] = 5e-6  # m


VSParams = params_type(VSConfig)


class VSState(NamedTuple):
    on_s: float = -1.0  # time since engaged; < 0 while disengaged
    dq1: float = 0.0  # the paper law's integrated command
    dq2: float = 0.0


OFF = VSState()


@jit
def soft_deadband(x: float, width: float) -> float:
    if x > width:
        return x - width
    if x < -width:
        return x + width
    return 0.0


@jit
def momentum_target(
    p: VSParams, state: VSState, H_b: float, x_meas: float, dt: float
) -> tuple[float, VSState]:
    """The momentum law's coupling momentum L = H_b G_b x_b for this engaged tick, the
    gain ramped in since engaging."""
    on = state.on_s + dt if state.on_s >= 0.0 else 0.0
    return H_b * _ramped(p, on) * soft_deadband(x_meas, p.deadband), VSState(on, 0.0, 0.0)


@jit
def _ramped(p: VSParams, on: float) -> float:
    return p.gain * (min(on / p.ramp_s, 1.0) if p.ramp_s > 0.0 else 1.0)


@jit
def vs_step(
    p: VSParams, state: VSState, pinv: Pinv, H_b: float, x_meas: float, v_est: float, dt: float
) -> tuple[float, float, VSState]:
    """One engaged tick for the suppressing arm (`pinv`: its damped H_bm⁺)."""
    if p.law != PAPER:
        L, state = momentum_target(p, state, H_b, x_meas, dt)
        return pinv.p1 * L, pinv.p2 * L, state
    on = state.on_s + dt if state.on_s >= 0.0 else 0.0
    a = H_b * _ramped(p, on) * v_est * dt
    d1, d2 = state.dq1 + pinv.p1 * a, state.dq2 + pinv.p2 * a
    return d1, d2, VSState(on, d1, d2)
