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
