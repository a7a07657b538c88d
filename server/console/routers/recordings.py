"""Recordings (SPEC §6, §7): list, rename, delete, download as MCAP or CSV, replay.

Comparisons and sweeps of a recording: routers/studies.py.

Every id is checked against the recording-id pattern and resolved inside the
recordings folder before any file is touched: `..`, encoded slashes, absolute
paths and symlinks all end in a 4xx with the reason."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator
from starlette.convertors import Convertor, register_url_convertor

from server.console.messages import Note, RecordingStatus, ReplayStatus
from server.console.routers.contract import (
    GUARD,
    SERIES_COLUMNS,
    Recording,
    Status,
    errors,
)
from server.console.routers.deps import ConsoleDep, SourceDep
from server.console.state import Console
from server.control.modes import PRESETS
from server.errors import ConfigError, InputFileError
from server.recording.as_csv import csv_chunks
from server.recording.as_mcap import mcap_chunks
from server.recording.series import MAX_COLUMNS, series
from server.recording.store import (
    ID_RE,
    NAME_MAX,
    RecordingBusyError,
    RecordingError,
    RecordingNotFoundError,
)

# 1 to MAX_COLUMNS log columns, comma-separated (a recording of the other model refuses
# the columns it does not hold: 422)
_ONE = "(?:" + "|".join(SERIES_COLUMNS) + ")"
COLUMNS_PATTERN = f"^{_ONE}(?:,{_ONE}){{0,{MAX_COLUMNS - 1}}}$"

router = APIRouter(prefix="/api", tags=["recordings"], responses=errors(*GUARD))


class _RecordingId(Convertor[str]):
    """A path segment that is a recording id, and nothing else: `{rec_id}` never
    matches `ID.mcap` (whose Allow would then list this path's methods too), and a
    malformed id is no such path (404)."""

    regex = ID_RE.pattern.strip("^$")

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


register_url_convertor("recid", _RecordingId())
# the id as the document declares it (the router has matched it already)
RecId = Annotated[str, Path(pattern=ID_RE.pattern, description="a recording id")]


def http_error(exc: RecordingError) -> HTTPException:
    if isinstance(exc, RecordingNotFoundError):
        return HTTPException(404, str(exc))
    if isinstance(exc, RecordingBusyError):
        return HTTPException(409, str(exc))
    return HTTPException(400, str(exc))


# A name the store takes: printable, not blank (RecordingStore.rename).
PRINTABLE = r"^[^\x00-\x1f]*[^\s\x00-\x1f][^\x00-\x1f]*$"


class RecordingUpdate(BaseModel):
    """A new name, the keep mark (retention never deletes a kept one), or both."""

    # strict: `{"keep": 0}` is not a yes; the document says one of the two is needed
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"minProperties": 1})

    # (absent, not null: the document and the server agree on what a body may hold)
    name: Annotated[str, Field(min_length=1, max_length=NAME_MAX, pattern=PRINTABLE)] = None  # type: ignore[assignment]
    keep: bool = None  # type: ignore[assignment]

    @model_validator(mode="after")
    def _something(self) -> RecordingUpdate:
        if self.name is None and self.keep is None:
            raise ValueError("give a name, keep, or both")
        return self


class ReplayStart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # no lax coercion of a body

    recording: Annotated[str, Field(pattern=ID_RE.pattern)]
    preset: Annotated[str, Field(max_length=64, json_schema_extra={"enum": list(PRESETS)})]
    # the recording's own mode changes, e-stops and resets at their times (SPEC §7)
    events: Literal["apply", "ignore"] = "apply"


@router.get("/recordings", response_model=list[Recording], responses=errors(503))
def list_recordings(console: ConsoleDep) -> list[dict[str, Any]]:
    """Newest first: id, name, started, duration_s, active, size (bytes), ticks..."""
    try:
        return console.store.list()
    except OSError as exc:
        raise HTTPException(
            503, f"cannot read the recordings folder {console.store.root}: {exc.strerror}"
        ) from None


@router.get("/recordings/status", response_model=RecordingStatus)
def recorder_status(console: ConsoleDep) -> dict[str, Any]:
    """The recording being written now: ticks, lost ticks, writer lag, last error."""
    return console.recorder.status()


def _download(console: Console, rec_id: str, kind: str) -> StreamingResponse:
    try:
        meta = console.store.meta(rec_id)
        console.store.ticks_file(rec_id)
    except RecordingError as exc:
        raise http_error(exc) from None
    make, media = (mcap_chunks, "application/octet-stream")
    if kind == "csv":
        make, media = csv_chunks, "text/csv"
    filename = f"trep-{meta.id}.{kind}"
    return StreamingResponse(
        make(console.store, rec_id),
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get(
    "/recordings/{rec_id:recid}.mcap",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "the MCAP file"},
        **errors(400, 404),
    },
)
def download_mcap(rec_id: RecId, console: ConsoleDep) -> StreamingResponse:
    """The recording as MCAP: JSON-schema channels /state (every tick), /input, /modes,
    /events; zstd chunks; opens and plots in Foxglove."""
    return _download(console, rec_id, "mcap")


@router.get(
    "/recordings/{rec_id:recid}.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "the §8.2 columns, a row a tick"},
        **errors(400, 404),
    },
)
def download_csv(rec_id: RecId, console: ConsoleDep) -> StreamingResponse:
    """The recording as CSV: the SPEC §8.2 columns, one row per control tick."""
    return _download(console, rec_id, "csv")


@router.get("/recordings/{rec_id:recid}", response_model=Recording, responses=errors(400, 404))
def get_recording(rec_id: RecId, console: ConsoleDep) -> dict[str, Any]:
    try:
        return console.store.describe(console.store.meta(rec_id))
    except RecordingError as exc:
        raise http_error(exc) from None


@router.get("/recordings/{rec_id:recid}/series", responses=errors(400, 404, 422))
def get_series(
    rec_id: RecId,
    console: ConsoleDep,
    columns: Annotated[str, Query(max_length=200, pattern=COLUMNS_PATTERN)] = "x_b",
    hz: Annotated[float, Query(ge=1.0, le=200.0)] = 50.0,
) -> dict[str, Any]:
    """Named §8.2 columns thinned to `hz` (session time `t`): to overlay a recording on
    the live plots.  The live recording: up to now."""
    try:
        return series(console.store, rec_id, columns.split(","), hz)
    except RecordingError as exc:
        raise http_error(exc) from None
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None


@router.patch(
    "/recordings/{rec_id:recid}", response_model=Recording, responses=errors(400, 404, 422, 507)
)
def update_recording(rec_id: RecId, body: RecordingUpdate, console: ConsoleDep) -> dict[str, Any]:
    try:
        out = console.store.rename(rec_id, body.name) if body.name is not None else None
        if body.keep is not None:
            out = console.store.set_keep(rec_id, body.keep)
        assert out is not None
        return out
    except RecordingError as exc:
        raise http_error(exc) from None
    except OSError as exc:
        raise HTTPException(507, f"cannot change the recording: {exc.strerror}") from None


@router.delete("/recordings/{rec_id:recid}", responses=errors(400, 404, 409, 500))
def delete_recording(rec_id: RecId, console: ConsoleDep) -> Status:
    try:
        console.store.delete(rec_id)
    except RecordingError as exc:
        raise http_error(exc) from None
    except OSError as exc:
        raise HTTPException(500, f"cannot delete: {exc.strerror}") from None
    return Status(status=f"recording {rec_id} deleted")


class MarkIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    note: Note


class Marked(BaseModel):
    status: str
    recording: str


@router.post("/recordings/mark", response_model=Marked, responses=errors(409, 422))
def mark(body: MarkIn, console: ConsoleDep, source: SourceDep) -> dict[str, Any]:
    """A `mark` event with its note in the live recording (SPEC §7): shown in the plots,
    the event log and Foxglove, and kept with the recording (its MCAP's /events).
    409 while nothing is being recorded."""
    try:
        rec = console.mark(body.note, source)
    except RecordingError as exc:
        raise http_error(exc) from None
    return {"status": "marked", "recording": rec}


class Split(BaseModel):
    status: str
    ended: str = Field(description="the recording that ended")
    recording: str = Field(description="the recording that began")


@router.post("/recordings/split", response_model=Split, responses=errors(409))
def split(console: ConsoleDep, source: SourceDep) -> dict[str, Any]:
    """The live recording ends and the next begins, the session going on (SPEC §7: one
    recording per trial).  409 while nothing is being recorded."""
    try:
        old, new = console.split(source)
    except RecordingError as exc:
        raise http_error(exc) from None
    return {"status": "split", "ended": old, "recording": new}


@router.get("/replay", response_model=ReplayStatus | None)
def replay_status(console: ConsoleDep) -> dict[str, Any] | None:
    return console.replay_status()


@router.post("/replay", response_model=ReplayStatus, responses=errors(400, 404, 409, 422))
async def replay_start(body: ReplayStart, console: ConsoleDep) -> dict[str, Any]:
    """Replay a recording's operator input through a preset on the live plant (from home).
    Pages cannot drive until it ends or is stopped."""
    try:
        return await console.start_replay(body.recording, body.preset, body.events == "apply")
    except RecordingError as exc:
        raise http_error(exc) from None
    except (ConfigError, InputFileError) as exc:
        raise HTTPException(422, str(exc)) from None


@router.post("/replay/{action}", response_model=ReplayStatus | None, responses=errors(409, 422))
async def replay_control(
    action: Literal["pause", "resume", "stop"], console: ConsoleDep, source: SourceDep
) -> dict[str, Any] | None:
    """pause, resume or stop the replay."""
    player = console.player
    if player is None or not player.active:
        raise HTTPException(409, "no replay is running; start one with POST /api/replay")
    if action == "pause":
        player.pause()
    elif action == "resume":
        player.resume()
    else:
        await console.stop_replay(console.who(source))
    return console.replay_status()
