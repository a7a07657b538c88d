"""Per-arm roles, IK choices and the named presets of SPEC §4.4."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from server.errors import ConfigError

Role = Literal["teleop", "hold"]
IK = Literal["sc", "dls", "jinv"]


class ArmMode(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    role: Role = "hold"
    ik: IK = "sc"  # used when role is teleop
    latch: bool = True  # SC sign latch


# Each preset names the modes of the two arms; everything else keeps its setting.
PRESETS: dict[str, dict[str, ArmMode]] = {
    "sc": {"upper": ArmMode(role="teleop", ik="sc", latch=True), "lower": ArmMode()},
    "sc-nolatch": {"upper": ArmMode(role="teleop", ik="sc", latch=False), "lower": ArmMode()},
    "dls": {"upper": ArmMode(role="teleop", ik="dls"), "lower": ArmMode()},
    "jinv": {"upper": ArmMode(role="teleop", ik="jinv"), "lower": ArmMode()},
}


def preset(name: str) -> dict[str, ArmMode]:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown preset '{name}'; known presets: {', '.join(PRESETS)}") from None
