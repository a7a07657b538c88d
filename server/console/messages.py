"""Typed websocket messages (SPEC §5, §6).  The browser's side is web/js/socket.js;
keep the two in step (the browser tests exercise every message type)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.signals import N_AXES, N_BUTTONS

Axis = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Button = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class InputMsg(BaseModel):
    """The pad (or keyboard) state, sent every animation frame."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["input"]
    seq: Annotated[int, Field(ge=0, le=2**53)]
    t: Annotated[float, Field(allow_inf_nan=False)]  # browser performance.now(), ms
    axes: Annotated[list[Axis], Field(min_length=N_AXES, max_length=N_AXES)]
    buttons: Annotated[list[Button], Field(min_length=N_BUTTONS, max_length=N_BUTTONS)]
    source: Literal["gamepad", "keyboard", "none"] = "gamepad"


class CommandMsg(BaseModel):
    """E-stop and reset from the page (the Escape key, the big button); taking control."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["estop", "reset", "take"]  # take: take control from the holder


class ClientMsg(BaseModel):
    msg: Annotated[InputMsg | CommandMsg, Field(discriminator="type")]
