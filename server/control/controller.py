"""One control tick for both arms: operator command → roles → limits (SPEC §4.4).

Pure apart from the controller state it owns (SC latches, vibration-suppression
ramps, the base observer, the previous command for the acceleration limit, the
e-stop latch).  It never touches I/O: the loop (or replay) reads the plant,
calls `step` with the measured signals and writes the result.
"""

from __future__ import annotations

from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.control.arm import ArmOutput
from server.control.dls import DLSConfig, dls_step
from server.control.gamepad import InputConfig, OperatorCommand
from server.control.jinv import JInvConfig, jinv_step
from server.control.limits import LimitConfig, LimitShaper
from server.control.model import ArmKin, ArmParams, PlantParams, arm_kin
from server.control.modes import PRESETS, ArmMode, check_modes
from server.control.observer import BaseObserver, ObserverConfig
from server.control.reactionless import RNSConfig, compensate, pinv_row, project_rns
from server.control.sc import SCConfig, SCState, sc_step
from server.control.symmetric import mirror
from server.control.vibration import OFF, VSConfig, VSState, vs_step
from server.errors import ConfigError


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

    @model_validator(mode="after")
    def _legal_roles(self) -> ControlConfig:
        try:
            check_modes(self.upper, self.lower)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return self


class TickOutput(NamedTuple):
    dq: tuple[float, float, float, float]  # command to write, rad/s
    u: ArmOutput  # per-arm result before the limit shaper
    l: ArmOutput  # noqa: E741
    v_u: tuple[float, float]  # tip-velocity command the arm worked on, m/s
    v_l: tuple[float, float]
    kin_u: ArmKin
    kin_l: ArmKin
    scale: float
    flags: int
    estop: bool
    vs_u: bool  # this arm is suppressing vibration this tick
    vs_l: bool
    rns_singular: bool  # a reactionless/suppressing arm is at its algorithmic singularity
    xb_est: float  # observer's base state
    dxb_est: float


_ZERO2 = (0.0, 0.0)


class _Arm:
    """Mutable per-arm controller state."""

    __slots__ = ("sc", "vs")

    def __init__(self) -> None:
        self.sc = SCState()
        self.vs: VSState = OFF


class Controller:
    def __init__(
        self,
        cfg: ControlConfig,
        dt: float,
        arm: ArmParams | None = None,
        plant: PlantParams | None = None,
    ) -> None:
        self.cfg = cfg
        self.dt = dt
        self.arm = arm or ArmParams()
        self.plant = plant or PlantParams(arm=self.arm)
        self.shaper = LimitShaper(cfg.limits, dt)
        self.observer = BaseObserver(cfg.observer, self.plant, dt)
        self.reset()

    def reset(self) -> None:
        """Deliberate reset: clears the e-stop latch and all controller state."""
        self.u = _Arm()
        self.l = _Arm()
        self.estop = False
        self.shaper.reset()
        self.observer.reset()

    # -- per-arm pieces ---------------------------------------------------------------

    def _ik(self, mode: ArmMode, st: _Arm, kin: ArmKin, v: tuple[float, float]) -> ArmOutput:
        if mode.ik == "sc":
            out, st.sc = sc_step(self.cfg.sc, mode.latch, st.sc, kin, v[0], v[1])
            return out
        # Baselines keep σ following the posture so a switch to SC starts sane.
        _, st.sc = sc_step(self.cfg.sc, mode.latch, st.sc, kin, 0.0, 0.0)
        if mode.ik == "dls":
            return dls_step(self.cfg.dls, kin, v[0], v[1])
        return jinv_step(self.cfg.jinv, kin, v[0], v[1])

    def _idle(self, mode: ArmMode, st: _Arm, kin: ArmKin) -> ArmOutput:
        out, st.sc = sc_step(self.cfg.sc, mode.latch, st.sc, kin, 0.0, 0.0)
        return out

    def _suppress(self, st: _Arm, kin: ArmKin, x: float, v: float) -> tuple[float, float, bool]:
        p = pinv_row(kin, self.cfg.rns.h_min)
        d1, d2, st.vs = vs_step(self.cfg.vs, st.vs, p, self.plant.H_b, x, v, self.dt)
        return d1, d2, p.singular

    def _teleop(
        self,
        mode: ArmMode,
        st: _Arm,
        kin: ArmKin,
        v: tuple[float, float],
        live: bool,
        x: float,
        xd: float,
    ) -> tuple[ArmOutput, bool, bool]:
        out = self._ik(mode, st, kin, v)
        d1, d2 = out.dq1, out.dq2
        if mode.rns or mode.vs == "always":
            d1, d2 = project_rns(kin, d1, d2)
        suppress = live and (mode.vs == "always" or (mode.vs == "released" and v == _ZERO2))
        sing = False
        if suppress:
            s1, s2, sing = self._suppress(st, kin, x, xd)
            d1, d2 = d1 + s1, d2 + s2
        else:
            st.vs = OFF
        if mode.rns:
            sing = sing or pinv_row(kin, self.cfg.rns.h_min).singular
        return out._replace(dq1=d1, dq2=d2), suppress, sing

    def _upper(
        self, kin: ArmKin, v: tuple[float, float], live: bool, x: float, xd: float
    ) -> tuple[ArmOutput, bool, bool]:
        """The upper arm's command, whether it suppresses vibration, and whether it is
        at its algorithmic singularity."""
        mode = self.cfg.upper
        if mode.role == "teleop":
            return self._teleop(mode, self.u, kin, v, live, x, xd)
        out = self._idle(mode, self.u, kin)
        if mode.role == "suppress" and live:
            d1, d2, sing = self._suppress(self.u, kin, x, xd)
            return out._replace(dq1=d1, dq2=d2), True, sing
        self.u.vs = OFF
        return out, False, False

    def _lower(
        self,
        kin: ArmKin,
        kin_u: ArmKin,
        out_u: ArmOutput,
        q: tuple[float, ...],
        v: tuple[float, float],
        live: bool,
        x: float,
        xd: float,
    ) -> tuple[ArmOutput, bool, bool]:
        """The lower arm, which may follow the upper one (mirror, compensate)."""
        mode = self.cfg.lower
        if mode.role == "teleop":
            return self._teleop(mode, self.l, kin, v, live, x, xd)
        out = self._idle(mode, self.l, kin)
        d1 = d2 = 0.0
        vs = sing = False
        if mode.role == "mirror":
            d1, d2 = mirror(out_u.dq1, out_u.dq2)
        elif mode.role == "compensate":
            L_u = kin_u.hbm1 * out_u.dq1 + kin_u.hbm2 * out_u.dq2
            d1, d2, sing = compensate(self.cfg.rns, kin, q[2], q[3], L_u, drift=live)
        elif mode.role == "suppress" and live:
            d1, d2, sing = self._suppress(self.l, kin, x, xd)
            vs = True
        if not vs:
            self.l.vs = OFF
        if d1 != 0.0 or d2 != 0.0:
            out = out._replace(dq1=d1, dq2=d2)
        return out, vs, sing

    # -- the tick ---------------------------------------------------------------------

    def step(
        self, q: tuple[float, ...], dq: tuple[float, ...], defl: float, cmd: OperatorCommand
    ) -> TickOutput:
        """Measured joint angles and velocities (u1 u2 l1 l2), the gauge's deflection
        and the operator's command in; the limited joint-velocity command out."""
        if cmd.estop:
            self.estop = True
        kin_u = arm_kin(self.arm, q[0], q[1])
        kin_l = arm_kin(self.arm, q[2], q[3])
        coupling = (kin_u.hbm1 * dq[0] + kin_u.hbm2 * dq[1]
                    + kin_l.hbm1 * dq[2] + kin_l.hbm2 * dq[3])  # fmt: skip
        x, xd = self.observer.update(defl, coupling)
        live = cmd.deadman and not self.estop
        v_u = cmd.u if live and self.cfg.upper.role == "teleop" else _ZERO2
        v_l = cmd.l if live and self.cfg.lower.role == "teleop" else _ZERO2
        out_u, vs_u, sing_u = self._upper(kin_u, v_u, live, x, xd)
        out_l, vs_l, sing_l = self._lower(kin_l, kin_u, out_u, q, v_l, live, x, xd)
        if self.estop:
            shaped = self.shaper.stop()
        else:
            shaped = self.shaper.shape(q, (out_u.dq1, out_u.dq2, out_l.dq1, out_l.dq2))
        return TickOutput(
            shaped.dq, out_u, out_l, v_u, v_l, kin_u, kin_l, shaped.scale, shaped.flags,
            self.estop, vs_u, vs_l, sing_u or sing_l, x, xd,
        )  # fmt: skip
