"""One control tick for both arms: operator command → roles → limits (SPEC §4.4).

`control_step(params, state, measured…, command) -> (output, state')` is a pure,
compiled function: `params` is the validated ControlConfig flattened once before
the loop (a mode change flattens again; the code stays), `state` is everything the
controllers carry from tick to tick (SC latches, vibration-suppression ramps, the
base observer, the previous command for the acceleration limit, the e-stop latch).
It never touches I/O: the tick (control/tick.py) reads the plant, calls it and
writes the result.  `Controller` holds params and state for a Python caller.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from server.control.arm import ArmOutput
from server.control.config import (
    COMPENSATE,
    IK_DLS,
    IK_PINV,
    IK_SC,
    INITIAL,
    MIRROR,
    S_ESTOP,
    S_HOME_E0,
    S_HOME_LEFT,
    S_HOME_QUIET,
    S_HOME_READY,
    S_HOMING,
    S_PREV,
    SUPPRESS,
    TELEOP,
    VS_ALWAYS,
    VS_RELEASED,
    ControlConfig,
    Params,
    State,
    flatten,
    params_from,
    state_from,
)
from server.control.dls import dls_step
from server.control.gamepad import OperatorCommand
from server.control.homing import home_command
from server.control.jinv import jinv_step
from server.control.limits import LIMIT_NONFINITE, ZERO, Joints, Shaped, as_slots, shape, stop
from server.control.model import AnalyticModel, Arm3Kin, ArmKin, arm3_kin, arm_kin
from server.control.modes import ArmModeParams
from server.control.observer import observer_update
from server.control.reactionless import compensate, pinv_row, project_rns
from server.control.redundant import (
    feasible_share,
    pinv_step,
    sc_e_step,
    self_motion,
    singularity,
    tip_hold,
)
from server.control.sc import SCState, Sizes, sc_step
from server.control.symmetric import mirror
from server.control.vibration import OFF, VSState, momentum_target, vs_step
from server.jit import jit
from server.jit.codec import flat
from server.plant.base import first_nonfinite


class TickOutput(NamedTuple):
    dq: Joints  # command to write (the joint slots u1 u2 u3 l1 l2), rad/s
    u: ArmOutput  # per-arm result before the limit shaper (a 3-link arm's: det J_e)
    l: ArmOutput  # noqa: E741
    v_u: tuple[float, float]  # tip-velocity command the arm worked on, m/s
    v_l: tuple[float, float]
    ee: tuple[float, float, float, float]  # tips: u x, u y, l x, l y (m, from the shoulder)
    det_u: float  # det J of a 2-link upper arm; |n_J| = √det(J Jᵀ) of a 3-link one
    det_je: float  # det J_e of a 3-link upper arm (0 for a 2-link one)
    sing_u: int  # a 3-link upper arm's singularity (redundant.SING_*)
    scale: float
    flags: int
    estop: bool
    homing: bool  # a reset is driving the arms home; the operator is not
    vs_u: bool  # this arm is suppressing vibration this tick
    vs_l: bool
    rns_singular: bool  # a reactionless/suppressing arm is at its algorithmic singularity
    xb_est: float  # observer's base state
    dxb_est: float


# -- the compiled tick -----------------------------------------------------------------

_ZERO2 = (0.0, 0.0)
_NO_KIN3 = Arm3Kin(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@jit
def _with_dq(out: ArmOutput, d1: float, d2: float) -> ArmOutput:
    return ArmOutput(d1, d2, out.det, out.sigma, out.latched, out.mismatch, out.stalled)


@jit
def _ik(p: Params, sz: Sizes, mode: ArmModeParams, sc: SCState, kin: ArmKin, v):
    if mode.ik == IK_SC:
        return sc_step(p.sc, sz, mode.latch, sc, kin, v[0], v[1])
    # Baselines keep σ following the posture so a switch to SC starts sane.
    _, sc = sc_step(p.sc, sz, mode.latch, sc, kin, 0.0, 0.0)
    if mode.ik == IK_DLS:
        return dls_step(p.dls, kin, v[0], v[1]), sc
    return jinv_step(p.jinv, kin, v[0], v[1]), sc


@jit
def _suppress(p: Params, vs: VSState, kin: ArmKin, x: float, xd: float):
    """(dq1, dq2, algorithmic singularity, new VSState) of a suppressing arm."""
    pinv = pinv_row(kin, p.rns.h_min)
    d1, d2, vs = vs_step(p.vs, vs, pinv, p.H_b, x, xd, p.dt)
    return d1, d2, pinv.singular, vs


@jit
def _teleop(p, sz, mode, sc, vs, kin, v, live, x, xd):
    """A teleoperated arm: its IK, projected on its RNS if asked, with vibration
    suppression layered on.  (out, suppressing, singular, SCState, VSState)."""
    out, sc = _ik(p, sz, mode, sc, kin, v)
    d1, d2 = out.dq1, out.dq2
    if mode.rns or mode.vs == VS_ALWAYS:
        d1, d2 = project_rns(kin, d1, d2)
    suppress = _suppressing(mode, live, v)
    sing = False
    if suppress:
        s1, s2, sing, vs = _suppress(p, vs, kin, x, xd)
        d1, d2 = d1 + s1, d2 + s2
    else:
        vs = OFF
    if mode.rns:
        sing = sing or pinv_row(kin, p.rns.h_min).singular
    return _with_dq(out, d1, d2), suppress, sing, sc, vs


@jit
def _suppressing(mode: ArmModeParams, live: bool, v: tuple[float, float]) -> bool:
    """A teleop arm's suppression layer is on this tick."""
    released = v[0] == 0.0 and v[1] == 0.0
    return live and (mode.vs == VS_ALWAYS or (mode.vs == VS_RELEASED and released))


@jit
def _upper(p: Params, s: State, kin: ArmKin, v, live: bool, x: float, xd: float):
    """A 2-link upper arm: (out, joint 3 = 0, suppressing, singular, SCState, VSState,
    and a 3-link arm's tip hold, not held)."""
    mode = p.upper
    if mode.role == TELEOP:
        out, sup, sing, sc, vs = _teleop(p, p.sizes_u, mode, s.sc_u, s.vs_u, kin, v, live, x, xd)
        return out, 0.0, sup, sing, sc, vs, False, s.hold
    out, sc = sc_step(p.sc, p.sizes_u, mode.latch, s.sc_u, kin, 0.0, 0.0)
    if mode.role == SUPPRESS and live:
        d1, d2, sing, vs = _suppress(p, s.vs_u, kin, x, xd)
        return _with_dq(out, d1, d2), 0.0, True, sing, sc, vs, False, s.hold
    return out, 0.0, False, False, sc, OFF, False, s.hold


@jit
def _upper3(p: Params, s: State, k: Arm3Kin, v, live: bool, x: float, dq):
    """A 3-link upper arm (SPEC §4.5), same results as `_upper`: its IK (sc-e or pinv),
    then suppression by the self-motion, the tip left where it is."""
    mode = p.upper
    teleop = mode.role == TELEOP  # (v is zero unless it is)
    if teleop and mode.ik == IK_PINV:
        r = pinv_step(p.redundant, k, v[0], v[1])
        _, sc = sc_e_step(p.redundant, p.sizes_u, mode.latch, s.sc_u, k, 0.0, 0.0)  # σ follows
    else:
        r, sc = sc_e_step(p.redundant, p.sizes_u, mode.latch, s.sc_u, k, v[0], v[1])
    out, d3 = r.out, r.dq3
    suppress = _suppressing(mode, live, v) if teleop else mode.role == SUPPRESS and live
    vs = OFF
    held, hold = False, s.hold
    if suppress:
        L, vs = momentum_target(p.vs, s.vs_u, p.H_b, x, p.dt)
        m = self_motion(p.redundant, k, L)
        if v[0] == 0.0 and v[1] == 0.0 and p.redundant.hold_gain > 0.0:
            held, hold = True, s.hold if s.held else (k.x, k.y)  # where it was let go
            c1, c2, c3 = tip_hold(p.redundant, k, hold, dq)
            out, d3 = _with_dq(out, out.dq1 + c1, out.dq2 + c2), d3 + c3
            # the tip held still: the self-motion only as fast as the limits let it go
            f = feasible_share(
                p.limits.dq_max,
                p.limits.dv,
                (s.prev[0], s.prev[1], s.prev[2]),
                (out.dq1, out.dq2, d3),
                m,
            )
            m = (f * m[0], f * m[1], f * m[2])
        out, d3 = _with_dq(out, out.dq1 + m[0], out.dq2 + m[1]), d3 + m[2]
    sing = suppress and abs(k.det_e) < p.redundant.alg_eps
    return out, d3, suppress, sing, sc, vs, held, hold


@jit
def _lower(p: Params, s: State, kin: ArmKin, L_u: float, out_u: ArmOutput, q, v, live, x, xd):
    """The lower arm, which may follow the upper one (mirror, compensate its coupling
    momentum L_u)."""
    mode = p.lower
    if mode.role == TELEOP:
        return _teleop(p, p.sizes_l, mode, s.sc_l, s.vs_l, kin, v, live, x, xd)
    out, sc = sc_step(p.sc, p.sizes_l, mode.latch, s.sc_l, kin, 0.0, 0.0)
    d1 = d2 = 0.0
    suppressing = sing = False
    vs = OFF
    if mode.role == MIRROR:
        d1, d2 = mirror(out_u.dq1, out_u.dq2)
    elif mode.role == COMPENSATE:
        d1, d2, sing = compensate(p.rns, kin, q[3], q[4], L_u, live)
    elif mode.role == SUPPRESS and live:
        d1, d2, sing, vs = _suppress(p, s.vs_l, kin, x, xd)
        suppressing = True
    if d1 != 0.0 or d2 != 0.0:
        out = _with_dq(out, d1, d2)
    return out, suppressing, sing, sc, vs


@jit
def control_step(
    p: Params, s: State, q: Joints, dq: Joints, defl: float, cmd: OperatorCommand
) -> tuple[TickOutput, State]:
    """Measured joint angles and velocities (the slots u1 u2 u3 l1 l2), the gauge's
    deflection and the operator's command in; the limited joint-velocity command out.
    While a reset drives the arms home the operator moves nothing; an e-stop ends it."""
    estop = s.estop or cmd.estop
    homing = s.homing and not estop
    three = p.links_u == 3
    kin_u = arm_kin(p.geometry, q[0], q[1])
    k3 = arm3_kin(p.geometry_u, q[0], q[1], q[2]) if three else _NO_KIN3
    kin_l = arm_kin(p.geometry_l, q[3], q[4])
    if three:
        coupling_u = k3.h1 * dq[0] + k3.h2 * dq[1] + k3.h3 * dq[2]
    else:
        coupling_u = kin_u.hbm1 * dq[0] + kin_u.hbm2 * dq[1]
    obs = observer_update(
        p.observer, s.observer, defl, coupling_u + kin_l.hbm1 * dq[3] + kin_l.hbm2 * dq[4]
    )
    x, xd = obs.x, obs.v
    live = cmd.deadman and not estop and not homing
    v_u = cmd.u if live and p.upper.role == TELEOP else _ZERO2
    v_l = cmd.l if live and p.lower.role == TELEOP else _ZERO2
    if three:
        out_u, d3, vs_u, sing_u, sc_u, vss_u, held, hold = _upper3(p, s, k3, v_u, live, x, dq)
        L_u = k3.h1 * out_u.dq1 + k3.h2 * out_u.dq2 + k3.h3 * d3
        ee_u, det_u, kind = (k3.x, k3.y), k3.manip, singularity(p.redundant, k3)
    else:
        out_u, d3, vs_u, sing_u, sc_u, vss_u, held, hold = _upper(p, s, kin_u, v_u, live, x, xd)
        L_u = kin_u.hbm1 * out_u.dq1 + kin_u.hbm2 * out_u.dq2
        ee_u, det_u, kind = (kin_u.x, kin_u.y), kin_u.det, 0
    out_l, vs_l, sing_l, sc_l, vss_l = _lower(p, s, kin_l, L_u, out_u, q, v_l, live, x, xd)
    left = 0.0
    des = ZERO
    if estop:
        shaped = stop()
    elif homing:
        des, left = home_command(p.homing, p.ready if s.home_ready else p.home, q, p.breakaway)
        if p.homing.quiet > 0.0:  # the lower arm damps the base all the way home
            s1, s2, _, vss_l = _suppress(p, s.vs_l, kin_l, x, xd)
            des = (des[0], des[1], des[2], des[3] + s1, des[4] + s2)
        shaped = shape(p.limits, s.prev, q, des)
    else:
        des = (out_u.dq1, out_u.dq2, d3, out_l.dq1, out_l.dq2)
        shaped = shape(p.limits, s.prev, q, des)
    bad = first_nonfinite(des)
    if bad < 0:
        bad = first_nonfinite(shaped.dq)
    if bad >= 0:  # SPEC §10: the plant is handed that joint's command alone, refuses it
        # (every command zeroed, its fault latched, naming the joint); the arms stop here
        # as on an e-stop, whose next tick (stop()) leaves nothing non-finite in the state
        shaped = Shaped(_nan_at(bad), 0.0, shaped.flags | LIMIT_NONFINITE)
        estop = True
    out = TickOutput(
        shaped.dq,
        out_u,
        out_l,
        v_u,
        v_l,
        (ee_u[0], ee_u[1], kin_l.x, kin_l.y),
        det_u,
        k3.det_e,
        kind,
        shaped.scale,
        shaped.flags,
        estop,
        homing,
        vs_u,
        vs_l,
        sing_u or sing_l,
        x,
        xd,
    )
    quiet = 0.0
    if homing:  # quiet near home for quiet_s (the arms within tolerance, the base within quiet)
        near = left < p.homing.tolerance and abs(x) < p.homing.quiet
        quiet = s.home_quiet + p.dt if near or p.homing.quiet == 0.0 else 0.0
        if shaped.dq == ZERO and quiet >= p.homing.quiet_s:  # home, still, the base quiet:
            return out, INITIAL  # the controllers start afresh
    e0 = (s.home_e0 if s.home_e0 > 0.0 else left) if homing else 0.0
    return out, State(
        sc_u,
        sc_l,
        vss_u,
        vss_l,
        obs,
        held,
        hold,
        shaped.dq,
        estop,
        homing,
        e0,
        left,
        quiet,
        s.home_ready and homing,
    )


@jit
def _nan_at(slot: int) -> Joints:
    n = math.nan
    return (
        n if slot == 0 else 0.0,
        n if slot == 1 else 0.0,
        n if slot == 2 else 0.0,
        n if slot == 3 else 0.0,
        n if slot == 4 else 0.0,
    )


# -- for Python callers ---------------------------------------------------------------


class Controller:
    """The flattened configuration and the state between ticks, for the live loop
    and the tests, as flat arrays (`params`, `state` give them as namedtuples); the
    arithmetic is `control_step`'s."""

    def __init__(self, cfg: ControlConfig, dt: float, model: AnalyticModel | None = None) -> None:
        self.cfg = cfg
        self.dt = dt
        self.model = model or AnalyticModel()  # (the shipped 2-link TREP by default)
        self.p = flat(flatten(cfg, dt, self.model))
        self.s = flat(INITIAL)

    @property
    def params(self) -> Params:
        return params_from(self.p)

    @property
    def state(self) -> State:
        return state_from(self.s)

    def reset(self) -> None:
        """Clears the e-stop latch and all controller state at once (where the arms
        already are home: a replay's start, the tests)."""
        self.s[:] = flat(INITIAL)

    def request_home(self, ready: bool = False) -> None:
        """The operator's reset: the e-stop is lifted and the arms travel home (or to
        the bent ready posture) through the ticks that follow (control_step); the
        controllers start afresh there."""
        self.s[S_ESTOP] = 0.0
        self.s[S_HOMING] = 1.0
        self.s[S_HOME_READY] = float(ready)
        self.s[S_HOME_E0] = 0.0
        self.s[S_HOME_QUIET] = 0.0

    @property
    def homing(self) -> bool:
        return bool(self.s[S_HOMING])

    def home_progress(self) -> float:
        """0 → 1 while homing (the largest joint error against where it began)."""
        e0 = self.s[S_HOME_E0]
        return 1.0 - self.s[S_HOME_LEFT] / e0 if e0 > 0.0 else 0.0

    def reconfigure(self, cfg: ControlConfig) -> None:
        """New modes: controller state starts afresh, but the command does not jump,
        an e-stop stays and a travel home goes on."""
        p = flat(flatten(cfg, self.dt, self.model))
        self.cfg, self.p = cfg, p
        keep = self.s[S_PREV:].copy()  # the command, the e-stop, a travel home
        self.s[:] = flat(INITIAL)
        self.s[S_PREV:] = keep

    @property
    def estop(self) -> bool:
        return bool(self.s[S_ESTOP])

    def request_estop(self) -> None:
        self.s[S_ESTOP] = 1.0

    def step(
        self, q: tuple[float, ...], dq: tuple[float, ...], defl: float, cmd: OperatorCommand
    ) -> TickOutput:
        """One tick from Python (the tests); q, dq in the model's joint order."""
        out, state = control_step(self.params, self.state, as_slots(q), as_slots(dq), defl, cmd)
        self.s[:] = flat(state)
        return out
