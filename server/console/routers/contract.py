"""The HTTP API's contract (SPEC §6): the answers' models, the error bodies and which
status codes each route can give, so the OpenAPI document at /docs says what the
server does (tests/console/test_openapi.py holds the server to it)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from server.control.controller import ControlConfig
from server.control.modes import PRESETS
from server.overrides import leaf_schemas
from server.signals import ROW_COLUMNS, STATE_COLUMNS

PresetName = Literal[tuple(PRESETS)]  # type: ignore[valid-type]
# Each settable modes key (dotted) → its value's JSON schema, as ControlConfig declares
# it (links_u is the model's, not settable): a modes set's and a sweep grid's keys.
SETTABLE = leaf_schemas(ControlConfig, skip=("links_u",))
# The log columns a recording of either model may hold (t aside: every series has it)
SERIES_COLUMNS = tuple(c for c in ROW_COLUMNS if c != "t")


class Problem(BaseModel):
    """Every refusal of ours: what is wrong and what to do, never the input."""

    detail: str


class FieldProblem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class Invalid(BaseModel):
    """422: the request does not validate (where and what), or a setting is refused
    (a sentence)."""

    detail: list[FieldProblem] | str


WHY = {
    400: "a malformed request (a token in the URL, an id that is not one)",
    401: "the operator token is required (log in on /login, or Authorization: Bearer)",
    403: "refused: a request from another web site",
    404: "no such recording, file, comparison or training task",
    405: "the method is not allowed here (Allow names those that are)",
    409: "not now: the recording is being written, another job or training attempt runs, "
    "or the arms are e-stopped",
    413: "the request body is too large",
    422: "the request does not validate, or the setting is refused",
    429: "too many requests or wrong logins; retry after the Retry-After seconds",
    500: "the server could not do it (the message says why)",
    503: "the control process or the 3D view is not running yet, or the training database "
    "is unreachable",
    507: "the disk is full or not writable",
}
# Answered by the access guard before any route (console/auth.py): every /api route.
GUARD = (400, 401, 403, 405, 413, 429)


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The `responses=` of a route: the codes it can give, with their body models."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        out[code] = {"model": Invalid if code == 422 else Problem, "description": WHY[code]}
    return out


class Status(BaseModel):
    status: str  # a sentence: what was done, and what comes next


class ModesOut(BaseModel):
    preset: PresetName | None  # None: custom settings
    based_on: PresetName | None = Field(None, description="the preset last set")
    modified: dict[str, list[Any]] = Field(
        default_factory=dict, description="settings changed since: key → [the preset's, now]"
    )
    config: ControlConfig
    presets: list[PresetName]  # the model's
    links_u: Literal[2, 3] = Field(2, description="the model's upper arm: 3 links for `redundant`")


class ViewOut(BaseModel):
    magnification: float


class ControlHealth(BaseModel):
    running: bool
    process_alive: bool
    pid: int | None
    starts: int
    loop_hz: float | None
    overruns: float | None
    tick_p99_us: float | None
    stopped: str | None


class Health(BaseModel):
    model_config = ConfigDict(extra="allow")

    status: Literal["ok", "degraded"]
    control: ControlHealth
    recording: dict[str, Any]  # as GET /api/recordings/status
    replay: dict[str, Any] | None
    phantom: dict[str, Any]  # the predictive display's worker: active, rates, CPU (SPEC §12)
    plant: Literal["sim", "hardware"]
    plant_status: dict[str, float | str | None]
    viser_port: int
    clients: int


class Restarted(BaseModel):
    status: str
    pid: int | None


class Timing(BaseModel):
    bin_us: int
    bins: int
    tick: dict[int, int]
    late: dict[int, int]
    work: dict[int, int]


# GET /api/state: every §8.2 column by name at the top level (null where a plant has
# no such value), more columns after them, and the loop's status.
State = create_model(
    "State",
    __config__=ConfigDict(extra="allow"),
    status=(dict[str, float | bool | str | None], ...),
    **{c: (float | None, ...) for c in STATE_COLUMNS},
)


class Recording(BaseModel):
    id: str
    name: str
    started: str  # ISO 8601, UTC
    active: bool
    interrupted: bool
    lost_ticks: int
    control_dt: float
    preset: str | None
    server_pid: int
    ticks: int
    keep: bool
    links_u: int = Field(2, description="the model's upper arm; 3 adds the SPEC §2.6 columns")
    duration_s: float
    size: int = Field(description="bytes on disk: ticks, events and meta")
    task: dict[str, Any] | None = Field(None, description="a training attempt's task (§13)")
    operator: str | None = Field(None, description="a training attempt's operator (§13)")
    settings: dict[str, Any] | None = Field(
        None, description="the modes it started with that differ from its preset's defaults"
    )


class Comparison(BaseModel):
    recording: str
    presets: list[PresetName]
    state: Literal["running", "done", "failed"]
    done: int
    total: int
    error: str | None
    files: list[str]
    report: str | None


class SweepStatus(Comparison):
    grid: dict[str, list[str]] = Field(description="each --set key and its values")
