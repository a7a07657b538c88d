"""Training (SPEC §13): tasks, the attempt running, every attempt, leaderboards."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as FPath
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from server.console.messages import ReplayStatus
from server.console.routers.contract import GUARD, errors
from server.console.routers.deps import ConsoleDep
from server.errors import ConfigError, InputFileError
from server.recording.store import RecordingError, RecordingNotFoundError
from server.training.db import COLUMNS, DatabaseError
from server.training.live import TrainingBusyError
from server.training.tasks import KINDS, NAME_RE

router = APIRouter(prefix="/api/training", tags=["training"], responses=errors(*GUARD))

# an operator's name: printable, no control characters, not blank
OPERATOR_RE = r"^[^\x00-\x1f\x7f]*[^\s\x00-\x1f\x7f][^\x00-\x1f\x7f]*$"
TaskName = Annotated[str, Field(pattern=NAME_RE, max_length=40)]
Operator = Annotated[str, Field(min_length=1, max_length=60, pattern=OPERATOR_RE)]
CSV_FIELDS = (
    *COLUMNS,
    "reason",
    "path_efficiency",
    "base_peak_m",
    "base_rms_m",
    "limit_hits",
    "stalls",
    "sign_mismatches",
    "estops",
    "jerk_rms",
)


class TargetOut(BaseModel):
    x: float = Field(description="m, in the arm's base frame (from its shoulder)")
    y: float
    r: float = Field(description="the tolerance, m")
    arm: Literal["u", "l"]


class TaskOut(BaseModel):
    name: str
    kind: Literal[KINDS]  # type: ignore[valid-type]
    description: str
    model: str
    preset: str
    preset_locked: bool
    link_delay_s: float
    time_limit_s: float
    targets: list[TargetOut]


class TrainingStatus(BaseModel):
    database: str | None = Field(description="where attempts are written (no password)")
    error: str | None = Field(description="why the database is off or was last unreachable")
    pending: int = Field(description="attempts kept, to be written when the database is back")


class AttemptStart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    task: TaskName
    operator: Operator


class AttemptStatus(BaseModel):
    uid: str
    task: str
    kind: str
    operator: str
    state: Literal["countdown", "running", "done", "failed"]
    countdown_s: float
    elapsed_s: float
    time_limit_s: float
    targets: list[TargetOut]
    target_index: int | None = Field(description="the target to reach now (its step's first)")
    step_targets: list[int] = Field(description="the targets held together now (dual: both)")
    score: dict[str, Any] = Field(description="the score so far; the result once it ended")
    result: dict[str, Any] | None = Field(description="once done or failed: `trep score`'s")
    recording: str | None
    stored: bool | None = Field(description="written to the database (false: kept, pending)")
    error: str | None


class AttemptRow(BaseModel):
    id: int | None = Field(description="the database's id (null while not written yet)")
    task: str
    kind: str
    model: str
    operator: str
    started_at: str
    finished_at: str
    state: str
    completed: bool
    total: float
    time_s: float
    recording: str | None
    result: dict[str, Any]
    stored: bool


class LeaderRow(BaseModel):
    rank: int
    operator: str
    best: float
    attempts: int
    time_s: float
    completed: bool
    attempt: int
    recording: str | None
    finished_at: str


def _http(exc: Exception) -> HTTPException:
    if isinstance(exc, KeyError):
        return HTTPException(404, str(exc.args[0]))
    if isinstance(exc, TrainingBusyError | ConfigError):
        return HTTPException(409, str(exc))
    if isinstance(exc, DatabaseError):
        return HTTPException(503, str(exc))
    raise exc


@router.get("", response_model=TrainingStatus)
def status(console: ConsoleDep) -> dict[str, Any]:
    t = console.training
    db = t.db
    return {
        "database": db.where if db is not None else None,
        "error": t.off if db is None else db.error,
        "pending": len(db.pending()) if db is not None else 0,
    }


@router.get("/tasks", response_model=list[TaskOut])
def tasks(console: ConsoleDep) -> list[dict[str, Any]]:
    """The tasks this console offers: the shipped ones and the instructor's (--tasks)."""
    return console.training.task_list()


@router.post(
    "/attempts", response_model=AttemptStatus, status_code=201, responses=errors(404, 409, 422, 503)
)
async def start(body: AttemptStart, console: ConsoleDep) -> dict[str, Any]:
    """Start an attempt: the task's modes, the arms home, a countdown, then the clock.
    409 while another runs, the arms are e-stopped, a replay plays, or the task is for
    the other model; 503 with the database off."""
    try:
        return await console.training.start(body.task, body.operator.strip())
    except (KeyError, TrainingBusyError, ConfigError, DatabaseError) as exc:
        raise _http(exc) from None


@router.get("/attempts/current", response_model=AttemptStatus | None)
def current(console: ConsoleDep) -> dict[str, Any] | None:
    """The attempt running (or the last one, with its result); null before any."""
    a = console.training.current
    return a.status() if a is not None else None


@router.delete("/attempts/current", response_model=AttemptStatus, responses=errors(409))
async def abandon(console: ConsoleDep) -> dict[str, Any]:
    """Abandon the attempt running: it fails, and is kept like any other."""
    try:
        return await console.training.abandon()
    except TrainingBusyError as exc:
        raise _http(exc) from None


@router.post(
    "/attempts/{attempt_id}/watch",
    response_model=ReplayStatus,
    responses=errors(404, 409, 422, 503),
)
async def watch(
    attempt_id: Annotated[int, FPath(ge=1, le=2**31)], console: ConsoleDep
) -> dict[str, Any]:
    """Watch an attempt: its recording replayed in the console under its task's modes."""
    try:
        return await console.training.watch(attempt_id)
    except (KeyError, TrainingBusyError, DatabaseError) as exc:
        raise _http(exc) from None
    except RecordingError as exc:
        raise HTTPException(
            404 if isinstance(exc, RecordingNotFoundError) else 409, str(exc)
        ) from None
    except (ConfigError, InputFileError) as exc:
        raise HTTPException(422, str(exc)) from None


Filter = Annotated[str | None, Query(max_length=60, pattern=OPERATOR_RE)]


@router.get("/attempts", response_model=list[AttemptRow], responses=errors(422, 503))
def attempts(
    console: ConsoleDep, task: Filter = None, operator: Filter = None
) -> list[dict[str, Any]]:
    """Every attempt, newest first (filter by task, operator)."""
    try:
        return console.training.database().attempts(task, operator)
    except DatabaseError as exc:
        raise _http(exc) from None


@router.get(
    "/attempts.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "one row per attempt"},
        **errors(422, 503),
    },
)
def attempts_csv(
    console: ConsoleDep, task: Filter = None, operator: Filter = None
) -> StreamingResponse:
    try:
        rows = console.training.database().attempts(task, operator)
    except DatabaseError as exc:
        raise _http(exc) from None
    return StreamingResponse(
        _csv(rows),
        media_type="text/csv",
        headers={"Content-Disposition": 'attachment; filename="training-attempts.csv"'},
    )


def _csv(rows: list[dict[str, Any]]) -> Iterator[str]:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_FIELDS)
    for r in rows:
        res = r.get("result") or {}
        w.writerow([r.get(k, res.get(k)) if k in r else res.get(k) for k in CSV_FIELDS])
    yield buf.getvalue()


@router.get("/leaderboard", response_model=list[LeaderRow], responses=errors(404, 422, 503))
def leaderboard(
    console: ConsoleDep, task: Annotated[str, Query(pattern=NAME_RE, max_length=40)]
) -> list[dict[str, Any]]:
    """Each operator's best attempt at a task, best first."""
    try:
        console.training.task(task)
        return console.training.database().leaderboard(task)
    except (KeyError, DatabaseError) as exc:
        raise _http(exc) from None
