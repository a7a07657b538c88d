"""Operator input → tip-velocity commands (SPEC §5), a pure function.

Shared by headless replay and the live console, so both read a pad the same way.
Axes follow the Gamepad API's "standard" mapping: +y is *down*, so tip y = −axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.signals import N_AXES, N_BUTTONS

AxisIndex = Annotated[int, Field(ge=0, lt=N_AXES)]
ButtonIndex = Annotated[int, Field(ge=0, lt=N_BUTTONS)]


class InputConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    deadzone: Annotated[float, Field(ge=0.0, le=0.9, allow_inf_nan=False)] = 0.08
    speed: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.1  # m/s at full stick
    upper_axes: tuple[AxisIndex, AxisIndex] = (0, 1)
    lower_axes: tuple[AxisIndex, AxisIndex] = (2, 3)
    invert_y: bool = True  # the standard mapping reports +y down
    deadman_button: ButtonIndex = 4  # LB
    estop_button: ButtonIndex = 1  # B
    press_threshold: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5

    @model_validator(mode="after")
    def _distinct(self) -> InputConfig:
        if self.deadman_button == self.estop_button:
            raise ValueError("deadman_button and estop_button must differ")
        return self


class OperatorCommand(NamedTuple):
    """Tip-velocity commands in m/s (zero unless the deadman is held)."""

    u: tuple[float, float]
    l: tuple[float, float]  # noqa: E741 - "l" is the lower arm throughout SPEC
    deadman: bool
    estop: bool


NEUTRAL = OperatorCommand((0.0, 0.0), (0.0, 0.0), False, False)


def stick(cfg: InputConfig, ax: float, ay: float) -> tuple[float, float]:
    """Radial deadzone, rescaled so full deflection stays 1, times the speed scale."""
    y = -ay if cfg.invert_y else ay
    r = math.hypot(ax, y)
    if r <= cfg.deadzone:
        return 0.0, 0.0
    mag = min((r - cfg.deadzone) / (1.0 - cfg.deadzone), 1.0)
    k = cfg.speed * mag / r
    return ax * k, y * k


def map_input(cfg: InputConfig, axes: Sequence[float], buttons: Sequence[float]) -> OperatorCommand:
    th = cfg.press_threshold
    deadman = buttons[cfg.deadman_button] >= th
    estop = buttons[cfg.estop_button] >= th
    if not deadman or estop:
        return OperatorCommand((0.0, 0.0), (0.0, 0.0), deadman, estop)
    ua, la = cfg.upper_axes, cfg.lower_axes
    return OperatorCommand(
        stick(cfg, axes[ua[0]], axes[ua[1]]), stick(cfg, axes[la[0]], axes[la[1]]), True, False
    )


class Arbiter:
    """Whether the controllers act on the operator's command this tick (SPEC §10): the
    loop's rule (control/loop.py `operator`), and the ground's when it foretells the
    loop (ground/uplink.py `track`) — one rule, so the twin cannot drift from it.

    After a start, a reset, a server stall or a committed plan's end the deadman must be
    seen let go once; a plan's frames drive; a stale input is never acted on."""

    def __init__(self, armed: bool = False) -> None:
        self.armed = armed
        self.plan_drove = False  # the plan gave the last tick's input

    def plan_frame(self) -> None:
        """A committed plan's frame drives (the recording says armed, for a replay)."""
        self.armed = self.plan_drove = True

    def operator_frame(self) -> bool:
        """A tick the operator drives: True where a plan has just ended (its command is
        let go of, and the deadman must be let go again)."""
        ended = self.plan_drove
        if ended:
            self.plan_drove = self.armed = False
        return ended

    def landed(self, deadman: bool) -> None:
        """A fresh input: the deadman seen let go arms (a page with no pad counts)."""
        if not deadman:
            self.armed = True

    def disarm(self) -> None:
        """A reset or a stall: the deadman is let go before any motion."""
        self.armed = False

    def acts(self, stale: bool) -> bool:
        """The operator's command is acted on (else neutral, its e-stop kept)."""
        return self.armed and not stale
