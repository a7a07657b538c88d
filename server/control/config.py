"""The controllers' configuration, and the flat form the compiled tick reads (SPEC §11).

`ControlConfig` is the one validated object of every setting (each controller's
fields declared once, in its own module).  `flatten` turns it, with the analytic
model and the control period, into `Params`; `State` is what the controllers carry
from tick to tick.  Both cross into compiled code as flat float64 arrays whose
layout, and both codecs, are derived from these NamedTuples (server/jit/codec.py):
no index is numbered by hand.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.control.dls import DLSConfig, DLSParams
from server.control.gamepad import InputConfig
from server.control.homing import HomingConfig, HomingParams
from server.control.jinv import JInvConfig, JInvParams
from server.control.limits import ZERO, Joints, LimitConfig, LimitParams, limit_params
from server.control.model import HOME, AnalyticModel, Chain, det_e_max
from server.control.modes import (
    IKS,
    PRESETS,
    ROLES,
    VS_LAYERS,
    ArmMode,
    ArmModeParams,
    check_modes,
)
from server.control.observer import (
    ObserverConfig,
    ObserverParams,
    ObserverState,
    observer_params,
)
from server.control.reactionless import RNSConfig, RNSParams
from server.control.redundant import RedundantConfig, RedundantParams
from server.control.sc import DET_ZERO_REL, STALL_REL, SCConfig, SCParams, SCState, Sizes
from server.control.vibration import OFF, VSConfig, VSParams, VSState
from server.errors import ConfigError
from server.jit import jit
from server.jit.codec import flat_into, offset, size, unflat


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


# Codes of the mode names (their index among the Literals of control/modes.py).
TELEOP, HOLD, MIRROR, COMPENSATE, SUPPRESS = (
    ROLES.index(r) for r in ("teleop", "hold", "mirror", "compensate", "suppress")
)
IK_SC, IK_DLS, IK_JINV, IK_SC_E, IK_PINV = (
    IKS.index(k) for k in ("sc", "dls", "jinv", "sc-e", "pinv")
)
VS_OFF, VS_RELEASED, VS_ALWAYS = (VS_LAYERS.index(v) for v in ("off", "released", "always"))


class Params(NamedTuple):
    """Everything the compiled tick reads: the ControlConfig, the analytic model and
    the control period, as plain numbers."""

    upper: ArmModeParams
    lower: ArmModeParams
    sc: SCParams
    dls: DLSParams
    jinv: JInvParams
    rns: RNSParams
    vs: VSParams
    observer: ObserverParams
    limits: LimitParams
    geometry: tuple[float, float, float, float]  # a 2-link upper arm's (l1 l2 c1 c2)
    geometry_l: tuple[float, float, float, float]  # the lower arm's
    H_b: float
    dt: float
    homing: HomingParams
    home: Joints  # the joint slots, rad
    ready: Joints  # the reset's bent posture (READY_SLOTS), the joint slots, rad
    links_u: int  # 2 or 3
    geometry_u: tuple[float, float, float, float, float, float]  # a 3-link arm's Chain
    redundant: RedundantParams
    sizes_u: Sizes  # the upper arm's scales for SC (of J_e for a 3-link arm)
    sizes_l: Sizes
    breakaway: Joints  # each drive's friction over its kv, rad/s (the homing's feed-forward)


class State(NamedTuple):
    sc_u: SCState
    sc_l: SCState
    vs_u: VSState
    vs_l: VSState
    observer: ObserverState
    held: bool  # a 3-link arm holds its tip at `hold` (stick released, damping)
    hold: tuple[float, float]  # the tip where the stick was let go, m
    prev: Joints  # the last command written (the acceleration limit's reference)
    estop: bool  # latched until a deliberate reset
    homing: bool  # a reset's travel home is under way
    home_e0: float  # its largest joint error when it began (progress = 1 − left / e0)
    home_left: float  # the largest joint error now, rad
    home_quiet: float  # how long the base has been quiet near home, s (homing ends at quiet_s)
    home_ready: bool  # the travel is to the bent "ready" posture, not home


def flatten(cfg: ControlConfig, dt: float, model: AnalyticModel) -> Params:
    """Once before the loop starts, and again on a mode change."""
    upper, lower, plant = model.upper, model.lower, model.plant
    if lower.links != 2:
        raise ConfigError(f"the lower arm must have 2 links, the model's has {lower.links}")
    links = upper.links
    if links != cfg.links_u:
        raise ConfigError(
            f"the modes are for a {cfg.links_u}-link upper arm, the model's has {links}"
        )
    three = links == 3
    nu_max = float(cfg.input.speed)
    vs, red = cfg.vs.params(), cfg.redundant.params()
    if math.isnan(vs.gain):  # critical damping of this base (SPEC §4.3)
        vs = vs._replace(gain=2.0 * math.sqrt(plant.K_b / plant.H_b) - plant.D_b / plant.H_b)
    if math.isnan(red.alg_eps):
        red = red._replace(alg_eps=ALG_REL * det_e_max(upper) if three else 0.0)
    return Params(
        cfg.upper.params(),
        cfg.lower.params(),
        cfg.sc.params(),
        cfg.dls.params(),
        cfg.jinv.params(),
        cfg.rns.params(),
        vs,
        observer_params(cfg.observer, plant, dt),
        limit_params(cfg.limits, dt),
        (lower if three else upper).geometry,
        lower.geometry,
        float(plant.H_b),
        float(dt),
        cfg.homing.params(),
        HOME_SLOTS,
        READY_SLOTS[links],
        links,
        upper.geometry if three else (0.0,) * 6,
        red,
        sizes_of(upper, nu_max),
        sizes_of(lower, nu_max),
        model.breakaway,
    )


def sizes_of(ch: Chain, nu_max: float) -> Sizes:
    """An arm's scales for SC: the largest |det| (l1 l2 for 2 links at θ2 = ±90°; det J_e
    searched over the workspace for 3), the largest |adj(J) u_r| (of the reach, times
    the first moments for J_e, whose third row is H_bm)."""
    reach = sum(ch.lengths)
    if ch.links == 2:
        return Sizes(nu_max, DET_ZERO_REL * ch.lengths[0] * ch.lengths[1], STALL_REL * reach)
    moments = sum(abs(c) for c in ch.moments)
    return Sizes(nu_max, DET_ZERO_REL * det_e_max(ch), STALL_REL * reach * moments)


ALG_REL = 0.01  # an algorithmic singularity: |det J_e| under 1 % of its largest
HOME_SLOTS = (HOME[0], HOME[1], 0.0, HOME[0], HOME[1])  # both arms stretched along +y
# A reset's second posture (#35): home is exactly singular (the paper starts there), so
# a first drive from it stalls or folds an elbow; "ready" bends both elbows, the tips on
# the +y axis as at home, far from every singularity (2 links: det J 72 % of its
# largest; 3 links: det J_e 35 %, J's conditioning 0.34), inside every joint limit.
READY_SLOTS = {
    2: (HOME[0] - 0.4, 0.8, 0.0, HOME[0] + 0.4, -0.8),
    3: (1.0, 0.3, 1.4, HOME[0] + 0.4, -0.8),
}
Posture = Literal["home", "ready"]  # what a reset travels to
POSTURES = get_args(Posture)  # (a posture's index is what crosses the exchange)
INITIAL = State(
    SCState(1, False),
    SCState(1, False),
    OFF,
    OFF,
    ObserverState(),
    False,
    (0.0, 0.0),
    ZERO,
    False,
    False,
    0.0,
    0.0,
    0.0,
    False,
)

# -- the flat forms: what crosses from Python into compiled code every tick --------------
# (numba types a namedtuple argument in Python on every call, ~10 µs; an array in C)

N_PARAMS, N_STATE = size(Params), size(State)
S_PREV = offset(State, "prev")  # where the previous command starts in flat(State)
S_ESTOP, S_HOMING = offset(State, "estop"), offset(State, "homing")
S_HOME_E0, S_HOME_LEFT = offset(State, "home_e0"), offset(State, "home_left")
S_HOME_QUIET, S_HOME_READY = offset(State, "home_quiet"), offset(State, "home_ready")


@jit
def params_from(a: np.ndarray) -> Params:
    """The inverse of flat(Params)."""
    return unflat(a, 0, Params)


@jit
def state_from(a: np.ndarray) -> State:
    """The inverse of flat(State)."""
    return unflat(a, 0, State)


@jit
def state_into(s: State, a: np.ndarray) -> None:
    """flat(State), in place."""
    flat_into(s, a, 0)
