"""Every websocket message of the console, both ways, in one module (SPEC §5, §6).

The page's side (web/js/main.js) follows `docs/protocol.md`, which is written from
these classes; keep the three in step.  The browser tests exercise every type.

Page → server: `input` (the pad, every animation frame), `estop`, `reset`, `take`,
`name` (the operator's name for this page), `ping` (answered by `pong`).
Server → page: `hello` (once, on connect), `telemetry` (telemetry_hz, latest value
wins), `lease` (your control was taken), `pong`, `error` (a message was refused).
Floats that are not finite (a hardware plant has no true `dx_b`) go out as null.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.control.config import Posture
from server.ground.link import LinkConfig
from server.signals import N_AXES, N_BUTTONS

Axis = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Button = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]

# The header a console page sends with each of its requests: its page number (the
# hello's `you`), so the event log names its operator, not "api".
PAGE_HEADER = "x-trep-page"

# -- page → server -------------------------------------------------------------------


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
    # a reset's: where the arms travel (home, or the bent "ready"; control/config.py)
    posture: Posture | None = None


class NameMsg(BaseModel):
    """The operator's name for this page, typed once (kept by the browser): shown on
    the lease to every page instead of a number."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["name"]
    name: Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[^\x00-\x1f\x7f<>]+$")]


Note = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f<>]+$")]


class MarkMsg(BaseModel):
    """A mark in the recording (SPEC §7): a `mark` event with its note, from any page,
    shown in the plots, the event log and Foxglove."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["mark"]
    note: Note


class PingMsg(BaseModel):
    """For the page's latency figure (any page, driving or watching): answered at once
    with a `pong` carrying the same `t`."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["ping"]
    t: Annotated[float, Field(allow_inf_nan=False)]  # the page's performance.now(), ms


class ClientMsg(BaseModel):
    msg: Annotated[InputMsg | CommandMsg | NameMsg | MarkMsg | PingMsg, Field(discriminator="type")]


# -- server → page -------------------------------------------------------------------


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="null")


class HelloMsg(_Out):
    type: Literal["hello"] = "hello"
    you: int  # this page's id (pages are told apart by it)
    columns: list[str]  # the model's log columns (§8.2, then §2.6 for a 3-link arm)
    viser_port: int
    viser_path: str | None  # with a token the page may be remote: the view is relayed here
    auth: bool
    plant: str
    modes: dict[str, Any]  # as GET /api/modes
    staleness_ms: float
    insecure: bool = False  # served off loopback over plain HTTP (--insecure-http)
    det_max: float = 0.0625  # l1·l2, m²: |det J| at its largest (the haptics' scale)
    links_u: int = 2  # the model's upper arm: 3 links adds the columns of SPEC §2.6
    det_e_max: float = 1.0  # a 3-link arm's |det J_e| scale for the plot, kg m³
    # each arm's link lengths from the model file, m (the 2D view draws with them)
    link_lengths: dict[str, list[float]] = {"u": [0.1, 0.1], "l": [0.1, 0.1]}
    # "delayed": training with an e-stop that travels the uplink (SPEC §12)
    link_estop: Literal["immediate", "delayed"] = "immediate"


class LeaseStatus(_Out):
    holder: int | None  # the page that drives, if any
    since: float | None  # UNIX time the holder took it
    previous: int | None
    armed: bool = False  # the holder was seen with the deadman let go since it took over
    holder_name: str | None = None  # the operator's name on that page, if given
    names: dict[int, str] = {}  # every named page: id → name


class LeaseMsg(_Out):
    """To a page whose control was just taken by another."""

    type: Literal["lease"] = "lease"
    event: Literal["taken"] = "taken"
    by: int
    at: float | None
    by_name: str | None = None


class RecordingStatus(_Out):
    recording: str | None  # id of the recording being written
    name: str | None
    ticks: int
    duration_s: float
    lost_ticks: int
    lag_ms: float
    max_lag_ms: float
    error: str | None
    folder: str
    used_bytes: int  # all recordings in the folder, exports included
    free_bytes: int | None  # free on its disk (None before the first look)
    keep_bytes: float  # the retention limit (--keep-gb)


class ReplayStatus(_Out):
    recording: str
    preset: str
    state: Literal["playing", "paused", "done", "stopped"]
    position_s: float
    duration_s: float
    progress: float


class InFlight(_Out):
    """A stop or a reset sent from the ground through a delaying link (SPEC §12): when
    it lands onboard and when the ground will see it done, both from now."""

    what: Literal["estop", "reset"]
    lands_in_s: float  # 0: it has landed (an e-stop never waits for an emulated link)
    confirmed_in_s: float  # until the state that shows it comes down


class TelemetryMsg(_Out):
    """The loop's latest state by §8.2 name, its status (STATUS_FIELDS of
    control/exchange.py plus running, stopped, process_alive) and the console's."""

    type: Literal["telemetry"] = "telemetry"
    state: dict[str, float | None] | None  # None before the first tick / when down
    status: dict[str, float | bool | str | None]
    driver: int | None = None
    lease: LeaseStatus | None = None
    clients: int = 0
    recording: RecordingStatus
    replay: ReplayStatus | None
    t_server: float | None = None  # UNIX time
    you: int = 0  # set per page
    events_seq: int = 0  # the newest event's number (GET /api/events?after=N for them)
    link: LinkConfig | None = None  # the emulated space link in force (SPEC §12)
    t_onboard: float | None = None  # the onboard time (§8.2 t) of the state shown, s
    # the page whose input the loop had taken last when the state shown was made (None:
    # no page's): through a link a page's own input is in it a round trip after it began
    input_from: int | None = None
    # the phantom (SPEC §12): t_onboard (when the current input lands) and the §8.2
    # q_*, ee_*, x_b predicted then, and `band` (its ensemble's 95 % band there: tip_mm,
    # x_b_mm, None where it has none yet; `why` where it is wide); None while the link
    # delays nothing
    predicted: dict[str, float | dict[str, float | str | None]] | None = None
    # the phantom held against what came down: tip_mm, x_b_mm, their p95, checked, and
    # the band's coverage (the share of those inside it) and band_checked
    predict_err: dict[str, float] | None = None
    # a travelling e-stop's countdown, s (`--link-estop delayed`, training); else None
    estop_lands_in_s: float | None = None
    # the e-stops and resets sent and not yet seen done on the ground (a delaying link)
    in_flight: list[InFlight] = []
    # preview, then commit (SPEC §12): state idle | preview | sent | running | done |
    # aborted, and its reason
    plan: dict[str, str] | None = None
    # the fit watched live (SPEC §14): while the model no longer fits the robot, what
    # says so ("the model no longer fits the robot: x_b residual 41 µm, …"); else None
    fit: str | None = None


class PongMsg(_Out):
    type: Literal["pong"] = "pong"
    t: float  # as the ping had it


class ErrorMsg(_Out):
    type: Literal["error"] = "error"
    message: str
