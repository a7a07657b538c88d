"""Controllers of the redundant (3-link) arm (SPEC §4.5).

With h = H_bm (1x3) the extended Jacobian J_e = [J; h] maps θ̇ to [v; λ], the tip
velocity and the arm's coupling momentum.

- `sc-e`: θ̇ = σ b adj(J_e) [u_r; 0].  Since J_e adj(J_e) = det(J_e) I, the tip moves
  along σ sgn(det J_e) u_r at speed b |det J_e| and h θ̇ = 0 at every posture, singular
  ones included: tip teleoperation and reactionless motion with one arm.  σ is
  latched and b chosen exactly as in §4.1 (control/sc.py), on det J_e.
- Suppression by the self-motion: n_J = j1 × j2 spans the self-motion (J n_J = 0)
  and h · n_J = det J_e, so θ̇_vs = n_J det J_e / (det J_e² + ε²) · L sets the coupling
  momentum to L (the momentum law of §4.3) while the tip stays.  No σ on this term:
  after a crossing it would turn damping into anti-damping.
- `pinv`: the baseline, the tip by the damped pseudo-inverse of J alone (the
  variable damping of §4.1's DLS, on |n_J|, with its own settings), no reaction
  control.
- Singularities told apart: kinematic (J loses rank, |n_J| → 0) and algorithmic (J
  has full rank but det J_e = 0: the self-motion is itself reactionless).
"""

from __future__ import annotations

import math
from typing import Annotated, NamedTuple

from pydantic import Field

from server.control.arm import ArmOutput
from server.control.dls import damped_solve
from server.control.model import Arm3Kin, adj_e_mul, sgn
from server.control.sc import BMode, SCState, Sizes, sc_factor, sc_released
from server.control.vibration import soft_deadband
from server.jit import jit
from server.jit.codec import Declared, params_type

SING_NONE, SING_KINEMATIC, SING_ALGORITHMIC = 0, 1, 2


class RedundantConfig(Declared):
    b_mode: BMode = "tracking"
    # constant mode: tip speed b0 ν |det J_e|; with b0 = 1600 (kg m³)⁻¹ it equals the
    # command at θ_u = (90°, 90°, −90°), where det J_e = 6.2e-4 kg m³.
    b0: Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)] = 1600.0
    dq_cap: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 3.0  # rad/s
    # det J_e is about 2e-4 kg m³ at a typical posture (median over the workspace).
    # ε of the self-motion's damped inverse, kg m³
    eps: Annotated[float, Field(gt=0.0, le=1e-2, allow_inf_nan=False)] = 3e-5
    # |n_J| below this: near a kinematic singularity, m²; |det J_e| below alg_eps (J of
    # full rank): near an algorithmic one, kg m³.
    kin_eps: Annotated[float, Field(gt=0.0, le=1e-1, allow_inf_nan=False)] = 2e-3
    # None: 1 % of this model's largest |det J_e| (6.2e-6 kg m³ on `redundant`, where a
    # fixed 3e-5 labelled 8.7 % of random postures algorithmic; 1.8 % now)
    alg_eps: Annotated[float, Field(gt=0.0, le=1e-2, allow_inf_nan=False)] | None = None
    # pinv's variable damping, on |n_J| (m²): from pinv_w0 down, reaching λ_max at a
    # kinematic singularity (the 2-link DLS's figures by default; its own to tune).
    pinv_w0: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 2.6e-3
    pinv_lambda_max: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.03
    # While the stick is released and the arm damps by its self-motion, the tip is held
    # where it was let go: a reactionless correction K (hold − tip), 1/s (0: off), past a
    # soft deadband of a few encoder counts at the tip (or the arm would chase them).
    hold_gain: Annotated[float, Field(ge=0.0, le=300.0, allow_inf_nan=False)] = 100.0
    # and the tip's measured velocity fed back (the servos' lag on a turning self-motion
    # moves the tip before its position shows it): share of J·θ̇ taken off, 0 to 1
    hold_damping: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    hold_deadband: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] = 2e-5  # m


RedundantParams = params_type(RedundantConfig)


class Arm3Output(NamedTuple):
    """What a 3-link arm's controller returns: ArmOutput (det is det J_e) and joint 3."""

    out: ArmOutput
    dq3: float


@jit
def sc_e_step(
    p: RedundantParams, sz: Sizes, latch: bool, state: SCState, k: Arm3Kin, vx: float, vy: float
) -> tuple[Arm3Output, SCState]:
    """One tick of SC on the extended Jacobian."""
    nu = math.hypot(vx, vy)
    if nu == 0.0:  # interrupted, as in §4.1
        out, state = sc_released(k.det_e, sz, state)
        return Arm3Output(out, 0.0), state
    a1, a2, a3 = adj_e_mul(k, vx / nu, vy / nu)
    g, sigma, mismatch, stalled, state = sc_factor(
        p, sz, latch, state, k.det_e, nu, max(abs(a1), abs(a2), abs(a3))
    )
    out = ArmOutput(g * a1, g * a2, k.det_e, sigma, latch, mismatch, stalled)
    return Arm3Output(out, g * a3), state


@jit
def pinv_step(p: RedundantParams, k: Arm3Kin, vx: float, vy: float) -> Arm3Output:
    """θ̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v with λ² = λ_max² (1 − (w/w0)²) below w0, w = |n_J|."""
    s = sgn(k.det_e)
    sigma = s if s != 0 else 1
    if vx == 0.0 and vy == 0.0:
        return Arm3Output(ArmOutput(0.0, 0.0, k.det_e, sigma, False, False, False), 0.0)
    y1, y2, ok = damped_solve(
        k.manip,
        p.pinv_w0,
        p.pinv_lambda_max,
        k.j11 * k.j11 + k.j12 * k.j12 + k.j13 * k.j13,
        k.j11 * k.j21 + k.j12 * k.j22 + k.j13 * k.j23,
        k.j21 * k.j21 + k.j22 * k.j22 + k.j23 * k.j23,
        vx,
        vy,
    )
    if not ok:
        return Arm3Output(ArmOutput(0.0, 0.0, k.det_e, sigma, False, False, True), 0.0)
    d1, d2, d3 = k.j11 * y1 + k.j21 * y2, k.j12 * y1 + k.j22 * y2, k.j13 * y1 + k.j23 * y2
    stalled = abs(d1) + abs(d2) + abs(d3) < 1e-9
    return Arm3Output(ArmOutput(d1, d2, k.det_e, sigma, False, False, stalled), d3)


@jit
def _inverse_det_e(p: RedundantParams, k: Arm3Kin) -> float:
    """1 / det J_e, damped near det J_e = 0 (ε): what J_e⁻¹ = adj(J_e) / det J_e and
    the self-motion's scaling share."""
    return k.det_e / (k.det_e * k.det_e + p.eps * p.eps)


@jit
def self_motion(p: RedundantParams, k: Arm3Kin, L: float) -> tuple[float, float, float]:
    """The self-motion whose coupling momentum is L (damped near det J_e = 0): the tip
    does not move (J n_J = 0)."""
    c = _inverse_det_e(p, k) * L
    return c * k.n1, c * k.n2, c * k.n3


@jit
def tip_hold(p: RedundantParams, k: Arm3Kin, hold: tuple[float, float], dq):
    """The reactionless motion that takes the tip back toward `hold` (the paper's tip
    position control): θ̇ = J_e⁻¹ [K (hold − tip); 0], damped near det J_e = 0 as the
    self-motion is.  The self-motion's first-order stillness of the tip leaves a drift
    while it rotates; this closes the loop on it."""
    vx = p.hold_gain * soft_deadband(hold[0] - k.x, p.hold_deadband)
    vy = p.hold_gain * soft_deadband(hold[1] - k.y, p.hold_deadband)
    if p.hold_damping > 0.0:
        vx -= p.hold_damping * (k.j11 * dq[0] + k.j12 * dq[1] + k.j13 * dq[2])
        vy -= p.hold_damping * (k.j21 * dq[0] + k.j22 * dq[1] + k.j23 * dq[2])
    a1, a2, a3 = adj_e_mul(k, vx, vy)
    c = _inverse_det_e(p, k)
    return c * a1, c * a2, c * a3


@jit
def feasible_share(
    dq_max: float,
    dv: float,
    prev: tuple[float, float, float],
    base: tuple[float, float, float],
    m: tuple[float, float, float],
) -> float:
    """The largest f in [0, 1] with base + f·m within the joint speed limit and within
    one tick's acceleration of the last command `prev`, joint by joint (m: the
    self-motion, base: the rest of the arm's command).  The limit shaper would
    otherwise bend a too-fast self-motion off the null space, and the tip would move;
    scaled here it stays a self-motion.  0 where no share fits (the shaper decides)."""
    lo, hi = 0.0, 1.0
    for i in range(3):
        for r, lim in ((0.0, dq_max), (prev[i], dv)):
            a, b = r - lim - base[i], r + lim - base[i]  # f·m_i must lie in [a, b]
            if m[i] > 0.0:
                lo, hi = max(lo, a / m[i]), min(hi, b / m[i])
            elif m[i] < 0.0:
                lo, hi = max(lo, b / m[i]), min(hi, a / m[i])
    return hi if hi >= lo else 0.0


@jit
def singularity(p: RedundantParams, k: Arm3Kin) -> int:
    """SING_KINEMATIC where J loses rank, SING_ALGORITHMIC where only J_e does."""
    if k.manip < p.kin_eps:
        return SING_KINEMATIC
    if abs(k.det_e) < p.alg_eps:
        return SING_ALGORITHMIC
    return SING_NONE
