"""One control tick for both arms: operator command → per-arm method → limits.

Pure apart from the controller state it owns (the SC latches, the previous
command for the acceleration limit, the e-stop latch).  It never touches I/O: the
loop (or replay) reads the plant, calls `step` with measured angles and writes
the result.
"""

from __future__ import annotations

from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from server.control.arm import ArmOutput
from server.control.dls import DLSConfig, dls_step
from server.control.gamepad import InputConfig, OperatorCommand
from server.control.jinv import JInvConfig, jinv_step
from server.control.limits import LimitConfig, LimitShaper
from server.control.model import ArmKin, ArmParams, arm_kin
from server.control.modes import PRESETS, ArmMode
from server.control.sc import SCConfig, SCState, sc_step


class ControlConfig(BaseModel):
    """Everything the controllers need; one validated object (SPEC §4)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    upper: ArmMode = Field(default_factory=lambda: PRESETS["sc"]["upper"])
    lower: ArmMode = Field(default_factory=lambda: PRESETS["sc"]["lower"])
    sc: SCConfig = Field(default_factory=SCConfig)
    dls: DLSConfig = Field(default_factory=DLSConfig)
    jinv: JInvConfig = Field(default_factory=JInvConfig)
    input: InputConfig = Field(default_factory=InputConfig)
    limits: LimitConfig = Field(default_factory=LimitConfig)


class TickOutput(NamedTuple):
    dq: tuple[float, float, float, float]  # command to write, rad/s
    u: ArmOutput
    l: ArmOutput  # noqa: E741
    v_u: tuple[float, float]  # tip-velocity command the arm worked on, m/s
    v_l: tuple[float, float]
    kin_u: ArmKin
    kin_l: ArmKin
    scale: float
    flags: int
    estop: bool


_ZERO2 = (0.0, 0.0)


class Controller:
    def __init__(self, cfg: ControlConfig, dt: float, arm: ArmParams | None = None) -> None:
        self.cfg = cfg
        self.arm = arm or ArmParams()
        self.shaper = LimitShaper(cfg.limits, dt)
        self.reset()

    def reset(self) -> None:
        """Deliberate reset: clears the e-stop latch and all controller state."""
        self.sc_u = SCState()
        self.sc_l = SCState()
        self.estop = False
        self.shaper.reset()

    def _arm(
        self, mode: ArmMode, state: SCState, kin: ArmKin, v: tuple[float, float]
    ) -> tuple[ArmOutput, SCState]:
        if mode.role != "teleop" or mode.ik == "sc":
            # hold: SC with no command, so σ keeps following the posture.
            return sc_step(self.cfg.sc, mode.latch, state, kin, *v)
        if mode.ik == "dls":
            return dls_step(self.cfg.dls, kin, *v), state
        return jinv_step(self.cfg.jinv, kin, *v), state

    def step(self, q: tuple[float, ...], cmd: OperatorCommand) -> TickOutput:
        cfg = self.cfg
        if cmd.estop:
            self.estop = True
        kin_u = arm_kin(self.arm, q[0], q[1])
        kin_l = arm_kin(self.arm, q[2], q[3])
        live = not self.estop
        v_u = cmd.u if live and cfg.upper.role == "teleop" else _ZERO2
        v_l = cmd.l if live and cfg.lower.role == "teleop" else _ZERO2
        out_u, self.sc_u = self._arm(cfg.upper, self.sc_u, kin_u, v_u)
        out_l, self.sc_l = self._arm(cfg.lower, self.sc_l, kin_l, v_l)
        if self.estop:
            shaped = self.shaper.stop()
        else:
            shaped = self.shaper.shape(q, (out_u.dq1, out_u.dq2, out_l.dq1, out_l.dq2))
        return TickOutput(
            shaped.dq, out_u, out_l, v_u, v_l, kin_u, kin_l, shaped.scale, shaped.flags, self.estop
        )
