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

from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.control.arm import ArmOutput
from server.control.dls import DLSConfig, DLSParams, dls_step
from server.control.gamepad import InputConfig, OperatorCommand
from server.control.homing import HomingConfig, HomingParams, home_command
from server.control.jinv import JInvConfig, jinv_step
from server.control.limits import (
    ZERO,
    Joints,
    LimitConfig,
    LimitParams,
    as_slots,
    limit_params,
    shape,
    stop,
)
from server.control.model import (
    HOME,
    Arm3Kin,
    ArmKin,
    ArmParams,
    Chain,
    PlantParams,
    arm3_kin,
    arm_kin,
)
from server.control.modes import IKS, PRESETS, ROLES, VS_LAYERS, ArmMode, check_modes
from server.control.observer import (
    ObserverConfig,
    ObserverParams,
    ObserverState,
    observer_params,
    observer_update,
)
from server.control.reactionless import RNSConfig, RNSParams, compensate, pinv_row, project_rns
from server.control.redundant import (
    RedundantConfig,
    RedundantParams,
    pinv_step,
    sc_e_step,
    self_motion,
    singularity,
)
from server.control.sc import SCConfig, SCParams, SCState, sc_step
from server.control.symmetric import mirror
from server.control.vibration import OFF, VSConfig, VSParams, VSState, momentum_target, vs_step
from server.errors import ConfigError
from server.jit import jit


class ControlConfig(BaseModel):
    """Everything the controllers need; one validated object (SPEC §4)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    upper: ArmMode = Field(default_factory=lambda: PRESETS["sc"]["upper"])
    lower: ArmMode = Field(default_factory=lambda: PRESETS["sc"]["lower"])
    sc: SCConfig = Field(default_factory=SCConfig)
    dls: DLSConfig = Field(default_factory=DLSConfig)
    jinv: JInvConfig = Field(default_factory=JInvConfig)
    rns: RNSConfig = Field(default_factory=RNSConfig)
    vs: VSConfig = Field(default_factory=VSConfig)
    observer: ObserverConfig = Field(default_factory=ObserverConfig)
    input: InputConfig = Field(default_factory=InputConfig)
    limits: LimitConfig = Field(default_factory=LimitConfig)
    homing: HomingConfig = Field(default_factory=HomingConfig)
    redundant: RedundantConfig = Field(default_factory=RedundantConfig)
    # The upper arm's links in the model driven: set from the model by the server and
    # the tools (a mode document for the other model is refused).
    links_u: Literal[2, 3] = 2

    @model_validator(mode="after")
    def _legal_roles(self) -> ControlConfig:
        try:
            check_modes(self.upper, self.lower, self.links_u)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        if self.links_u == 3 and self.upper.suppresses() and self.vs.law == "paper":
            raise ValueError(
                "the 3-link arm suppresses by its self-motion with the momentum law; "
                "set vs.law to 'momentum'"
            )
        return self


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


# -- the configuration, flattened ------------------------------------------------------

# Codes of the mode names (the order of the Literals in control/modes.py).
TELEOP, HOLD, MIRROR, COMPENSATE, SUPPRESS = range(5)
IK_SC, IK_DLS, IK_JINV, IK_SC_E, IK_PINV = range(5)
VS_OFF, VS_RELEASED, VS_ALWAYS = range(3)


class ModeParams(NamedTuple):
    role: int
    ik: int
    latch: bool
    rns: bool
    vs: int


class Params(NamedTuple):
    """Everything the compiled tick reads: the ControlConfig, the analytic model and
    the control period, as plain numbers."""

    upper: ModeParams
    lower: ModeParams
    sc: SCParams
    dls: DLSParams
    jinv: float  # the inverse Jacobian's joint-speed clamp
    rns: RNSParams
    vs: VSParams
    observer: ObserverParams
    limits: LimitParams
    geometry: tuple[float, float, float, float]  # a 2-link arm's (l1 l2 c1 c2)
    H_b: float
    dt: float
    homing: HomingParams
    home: Joints  # the joint slots, rad
    links_u: int  # 2 or 3
    geometry_u: tuple[float, float, float, float, float, float]  # a 3-link arm's Chain
    redundant: RedundantParams


class State(NamedTuple):
    sc_u: SCState
    sc_l: SCState
    vs_u: VSState
    vs_l: VSState
    observer: ObserverState
    prev: Joints  # the last command written (the acceleration limit's reference)
    estop: bool  # latched until a deliberate reset
    homing: bool  # a reset's travel home is under way
    home_e0: float  # its largest joint error when it began (progress = 1 − left / e0)
    home_left: float  # the largest joint error now, rad


def mode_params(m: ArmMode) -> ModeParams:
    return ModeParams(ROLES.index(m.role), IKS.index(m.ik), m.latch, m.rns, VS_LAYERS.index(m.vs))


def flatten(
    cfg: ControlConfig, dt: float, arm: ArmParams, plant: PlantParams, upper: Chain | None = None
) -> Params:
    """Once before the loop starts, and again on a mode change.  `upper`: the upper
    arm's model when it has 3 links (the lower arm, and a 2-link upper one, are `arm`)."""
    links = upper.links if upper is not None else 2
    if links != cfg.links_u:
        raise ConfigError(
            f"the modes are for a {cfg.links_u}-link upper arm, the model's has {links}"
        )
    g3 = upper.geometry if upper is not None else (0.0,) * 6
    return Params(
        mode_params(cfg.upper), mode_params(cfg.lower), cfg.sc.params(), cfg.dls.params(),
        cfg.jinv.params(), cfg.rns.params(), cfg.vs.params(),
        observer_params(cfg.observer, plant, dt), limit_params(cfg.limits, dt),
        arm.geometry, float(plant.H_b), float(dt), cfg.homing.params(), HOME_SLOTS,
        links, tuple(float(v) for v in g3), cfg.redundant.params(),
    )  # fmt: skip


HOME_SLOTS = (HOME[0], HOME[1], 0.0, HOME[0], HOME[1])  # both arms stretched along +y
INITIAL = State(
    SCState(1, False), SCState(1, False), OFF, OFF, ObserverState(), ZERO, False, False, 0.0, 0.0
)


# -- flat forms: what crosses from Python into compiled code every tick ------------------
# (numba types a namedtuple argument in Python on every call, ~10 µs; an array in C)


def flat(t: tuple) -> np.ndarray:
    """A (nested) namedtuple of numbers as float64, its fields in order."""
    out: list[float] = []

    def walk(x) -> None:
        if isinstance(x, tuple):
            for v in x:
                walk(v)
        else:
            out.append(float(x))

    walk(t)
    return np.array(out)


@jit
def _mode(a, i: int) -> ModeParams:
    return ModeParams(int(a[i]), int(a[i + 1]), a[i + 2] != 0.0, a[i + 3] != 0.0, int(a[i + 4]))


@jit
def _four(a, i: int) -> tuple[float, float, float, float]:
    return (a[i], a[i + 1], a[i + 2], a[i + 3])


@jit
def _slots(a, i: int) -> Joints:
    return (a[i], a[i + 1], a[i + 2], a[i + 3], a[i + 4])


@jit
def params_from(a: np.ndarray) -> Params:
    """The inverse of flat(Params) (tests/control/test_controller.py holds them so)."""
    return Params(
        _mode(a, 0), _mode(a, 5),
        SCParams(a[10] != 0.0, a[11], a[12]), DLSParams(a[13], a[14]), a[15],
        RNSParams(a[16], a[17], a[18], a[19]), VSParams(a[20] != 0.0, a[21], a[22], a[23]),
        ObserverParams(a[24], a[25], a[26], a[27], a[28], a[29]),
        LimitParams(a[30], a[31], a[32], a[33], _slots(a, 34), _slots(a, 39)),
        _four(a, 44), a[48], a[49], HomingParams(a[50], a[51], a[52]), _slots(a, 53),
        int(a[58]), (a[59], a[60], a[61], a[62], a[63], a[64]),
        RedundantParams(a[65] != 0.0, a[66], a[67], a[68], a[69], a[70]),
    )  # fmt: skip


N_PARAMS = 71
N_STATE = 23
S_PREV = 14  # where the previous command starts in flat(State)
S_ESTOP = 19  # the e-stop latch
S_HOMING, S_HOME_E0, S_HOME_LEFT = 20, 21, 22


@jit
def state_from(a: np.ndarray) -> State:
    """The inverse of flat(State)."""
    return State(
        SCState(int(a[0]), a[1] != 0.0), SCState(int(a[2]), a[3] != 0.0),
        VSState(a[4], a[5], a[6]), VSState(a[7], a[8], a[9]),
        ObserverState(a[10], a[11], a[12], a[13] != 0.0), _slots(a, 14), a[19] != 0.0,
        a[20] != 0.0, a[21], a[22],
    )  # fmt: skip


@jit
def state_into(s: State, a: np.ndarray) -> None:
    """flat(State), in place."""
    a[0], a[1], a[2], a[3] = s.sc_u.sigma, s.sc_u.engaged, s.sc_l.sigma, s.sc_l.engaged
    a[4], a[5], a[6] = s.vs_u.on_s, s.vs_u.dq1, s.vs_u.dq2
    a[7], a[8], a[9] = s.vs_l.on_s, s.vs_l.dq1, s.vs_l.dq2
    o = s.observer
    a[10], a[11], a[12], a[13] = o.x, o.p, o.v, o.fresh
    a[14], a[15], a[16], a[17], a[18] = s.prev
    a[19] = s.estop
    a[20], a[21], a[22] = s.homing, s.home_e0, s.home_left


# -- the compiled tick -----------------------------------------------------------------

_ZERO2 = (0.0, 0.0)
_NO_KIN3 = Arm3Kin(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                   0.0, 0.0)  # fmt: skip


@jit
def _with_dq(out: ArmOutput, d1: float, d2: float) -> ArmOutput:
    return ArmOutput(d1, d2, out.det, out.sigma, out.latched, out.mismatch, out.stalled)


@jit
def _ik(p: Params, mode: ModeParams, sc: SCState, kin: ArmKin, v: tuple[float, float]):
    if mode.ik == IK_SC:
        return sc_step(p.sc, mode.latch, sc, kin, v[0], v[1])
    # Baselines keep σ following the posture so a switch to SC starts sane.
    _, sc = sc_step(p.sc, mode.latch, sc, kin, 0.0, 0.0)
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
def _teleop(p, mode, sc, vs, kin, v, live, x, xd):
    """A teleoperated arm: its IK, projected on its RNS if asked, with vibration
    suppression layered on.  (out, suppressing, singular, SCState, VSState)."""
    out, sc = _ik(p, mode, sc, kin, v)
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
def _suppressing(mode: ModeParams, live: bool, v: tuple[float, float]) -> bool:
    """A teleop arm's suppression layer is on this tick."""
    released = v[0] == 0.0 and v[1] == 0.0
    return live and (mode.vs == VS_ALWAYS or (mode.vs == VS_RELEASED and released))


@jit
def _upper(p: Params, s: State, kin: ArmKin, v, live: bool, x: float, xd: float):
    """A 2-link upper arm: (out, joint 3 = 0, suppressing, singular, SCState, VSState)."""
    mode = p.upper
    if mode.role == TELEOP:
        out, sup, sing, sc, vs = _teleop(p, mode, s.sc_u, s.vs_u, kin, v, live, x, xd)
        return out, 0.0, sup, sing, sc, vs
    out, sc = sc_step(p.sc, mode.latch, s.sc_u, kin, 0.0, 0.0)
    if mode.role == SUPPRESS and live:
        d1, d2, sing, vs = _suppress(p, s.vs_u, kin, x, xd)
        return _with_dq(out, d1, d2), 0.0, True, sing, sc, vs
    return out, 0.0, False, False, sc, OFF


@jit
def _upper3(p: Params, s: State, k: Arm3Kin, v, live: bool, x: float):
    """A 3-link upper arm (SPEC §4.5), same results as `_upper`: its IK (sc-e or pinv),
    then suppression by the self-motion, the tip left where it is."""
    mode = p.upper
    teleop = mode.role == TELEOP  # (v is zero unless it is)
    if teleop and mode.ik == IK_PINV:
        r = pinv_step(p.dls, k, v[0], v[1])
        _, sc = sc_e_step(p.redundant, mode.latch, s.sc_u, k, 0.0, 0.0)  # σ follows, as above
    else:
        r, sc = sc_e_step(p.redundant, mode.latch, s.sc_u, k, v[0], v[1])
    out, d3 = r.out, r.dq3
    suppress = _suppressing(mode, live, v) if teleop else mode.role == SUPPRESS and live
    vs = OFF
    if suppress:
        L, vs = momentum_target(p.vs, s.vs_u, p.H_b, x, p.dt)
        s1, s2, s3 = self_motion(p.redundant, k, L)
        out, d3 = _with_dq(out, out.dq1 + s1, out.dq2 + s2), d3 + s3
    sing = suppress and abs(k.det_e) < p.redundant.alg_eps
    return out, d3, suppress, sing, sc, vs


@jit
def _lower(p: Params, s: State, kin: ArmKin, L_u: float, out_u: ArmOutput, q, v, live, x, xd):
    """The lower arm, which may follow the upper one (mirror, compensate its coupling
    momentum L_u)."""
    mode = p.lower
    if mode.role == TELEOP:
        return _teleop(p, mode, s.sc_l, s.vs_l, kin, v, live, x, xd)
    out, sc = sc_step(p.sc, mode.latch, s.sc_l, kin, 0.0, 0.0)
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
    kin_l = arm_kin(p.geometry, q[3], q[4])
    if three:
        coupling_u = k3.h1 * dq[0] + k3.h2 * dq[1] + k3.h3 * dq[2]
    else:
        coupling_u = kin_u.hbm1 * dq[0] + kin_u.hbm2 * dq[1]
    obs = observer_update(p.observer, s.observer, defl,
                          coupling_u + kin_l.hbm1 * dq[3] + kin_l.hbm2 * dq[4])  # fmt: skip
    x, xd = obs.x, obs.v
    live = cmd.deadman and not estop and not homing
    v_u = cmd.u if live and p.upper.role == TELEOP else _ZERO2
    v_l = cmd.l if live and p.lower.role == TELEOP else _ZERO2
    if three:
        out_u, d3, vs_u, sing_u, sc_u, vss_u = _upper3(p, s, k3, v_u, live, x)
        L_u = k3.h1 * out_u.dq1 + k3.h2 * out_u.dq2 + k3.h3 * d3
        ee_u, det_u, kind = (k3.x, k3.y), k3.manip, singularity(p.redundant, k3)
    else:
        out_u, d3, vs_u, sing_u, sc_u, vss_u = _upper(p, s, kin_u, v_u, live, x, xd)
        L_u = kin_u.hbm1 * out_u.dq1 + kin_u.hbm2 * out_u.dq2
        ee_u, det_u, kind = (kin_u.x, kin_u.y), kin_u.det, 0
    out_l, vs_l, sing_l, sc_l, vss_l = _lower(p, s, kin_l, L_u, out_u, q, v_l, live, x, xd)
    left = 0.0
    if estop:
        shaped = stop()
    elif homing:
        des, left = home_command(p.homing, p.home, q)
        shaped = shape(p.limits, s.prev, q, des)
    else:
        des = (out_u.dq1, out_u.dq2, d3, out_l.dq1, out_l.dq2)
        shaped = shape(p.limits, s.prev, q, des)
    out = TickOutput(
        shaped.dq, out_u, out_l, v_u, v_l, (ee_u[0], ee_u[1], kin_l.x, kin_l.y), det_u,
        k3.det_e, kind, shaped.scale, shaped.flags, estop, homing, vs_u, vs_l, sing_u or sing_l,
        x, xd,
    )  # fmt: skip
    if homing and shaped.dq == ZERO:  # home, and still: the controllers start afresh
        return out, INITIAL
    e0 = (s.home_e0 if s.home_e0 > 0.0 else left) if homing else 0.0
    return out, State(sc_u, sc_l, vss_u, vss_l, obs, shaped.dq, estop, homing, e0, left)


# -- for Python callers ---------------------------------------------------------------


class Controller:
    """The flattened configuration and the state between ticks, for the live loop
    and the tests, as flat arrays (`params`, `state` give them as namedtuples); the
    arithmetic is `control_step`'s."""

    def __init__(
        self,
        cfg: ControlConfig,
        dt: float,
        arm: ArmParams | None = None,
        plant: PlantParams | None = None,
        upper: Chain | None = None,
    ) -> None:
        self.cfg = cfg
        self.dt = dt
        self.arm = arm or ArmParams()
        self.plant = plant or PlantParams(arm=self.arm)
        self.upper = upper  # a 3-link upper arm's model; None: the upper arm is `arm`
        self.p = flat(flatten(cfg, dt, self.arm, self.plant, upper))
        self.s = flat(INITIAL)
        self.cmd = np.zeros(cfg.links_u + 2)  # the plant's command, in its joint order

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

    def request_home(self) -> None:
        """The operator's reset: the e-stop is lifted and the arms travel home through
        the ticks that follow (control_step); the controllers start afresh there."""
        self.s[S_ESTOP] = 0.0
        self.s[S_HOMING] = 1.0
        self.s[S_HOME_E0] = 0.0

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
        p = flat(flatten(cfg, self.dt, self.arm, self.plant, self.upper))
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
