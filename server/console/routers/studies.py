"""Studies of a recording (SPEC §7): `trep compare` and `trep sweep` run from the
console in a process of their own, their progress polled and their reports served."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field

from server.console.routers.contract import (
    GUARD,
    SETTABLE,
    Comparison,
    PresetName,
    SweepStatus,
    errors,
)
from server.console.routers.deps import ConsoleDep
from server.console.routers.recordings import RecId, http_error
from server.console.state import Console
from server.control.config import ControlConfig
from server.control.modes import preset, presets_for
from server.errors import ConfigError
from server.jobs.comparisons import WHAT, Kind
from server.overrides import apply_overrides, parse_grid
from server.recording.store import RecordingError

router = APIRouter(prefix="/api", tags=["recordings"], responses=errors(*GUARD))


class CompareStart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # no lax coercion of a body

    presets: Literal["all"] | Annotated[list[PresetName], Field(min_length=1, max_length=32)] = (
        "all"
    )


@router.post(
    "/recordings/{rec_id:recid}/compare",
    status_code=202,
    response_model=Comparison,
    responses=errors(400, 404, 409, 422),
)
def compare_start(rec_id: RecId, body: CompareStart, console: ConsoleDep) -> dict[str, Any]:
    """Replay the recording's operator input under several presets, side by side
    (`trep compare`, in a process of its own); poll GET for progress, then fetch
    the report.  409 while the recording is being written or another comparison runs."""
    presets = _presets(body.presets, console)
    try:
        return console.comparisons.start(rec_id, presets).status(console.store)
    except RecordingError as exc:
        raise http_error(exc) from None


@router.get(
    "/recordings/{rec_id:recid}/compare", response_model=Comparison, responses=errors(400, 404)
)
def compare_status(rec_id: RecId, console: ConsoleDep) -> dict[str, Any]:
    return _status(rec_id, console, "compare")


def _presets(asked: Literal["all"] | list[str], console: Console) -> list[str]:
    """The presets a compare or sweep asked for, each once: the model's own only."""
    offered = presets_for(console.links_u)
    presets = list(offered) if asked == "all" else list(dict.fromkeys(asked))
    other = [p for p in presets if p not in offered]
    if other:
        raise HTTPException(
            422,
            f"preset(s) {', '.join(other)} are not this model's; its presets: {', '.join(offered)}",
        )
    return presets


def _status(rec_id: str, console: Console, kind: Kind) -> dict[str, Any]:
    try:
        console.store.meta(rec_id)
    except RecordingError as exc:
        raise http_error(exc) from None
    job = console.comparisons.get(rec_id, kind)
    if job is None:
        raise HTTPException(404, f"no {WHAT[kind]} of {rec_id} in this session; POST to start one")
    return job.status(console.store)


def _file(rec_id: str, name: str, console: Console, kind: Kind) -> FileResponse:
    try:
        path = console.comparisons.file(rec_id, name, kind)
    except RecordingError as exc:
        raise http_error(exc) from None
    except FileNotFoundError:
        raise HTTPException(
            404, f"no file '{name}' in a finished {WHAT[kind]} of {rec_id}"
        ) from None
    return FileResponse(
        path, media_type="application/octet-stream" if name.endswith(".parquet") else None
    )


def _files(*media: str) -> dict[int | str, dict[str, Any]]:
    """A finished study's files in the document: the media types it serves."""
    return {200: {"content": {m: {} for m in media}, "description": "the file"}, **errors(400, 404)}


@router.get(
    "/recordings/{rec_id:recid}/compare/{name}",
    response_class=FileResponse,
    responses=_files("text/html", "text/markdown", "application/json", "image/png", "text/csv"),
)
def compare_file(rec_id: RecId, name: str, console: ConsoleDep) -> FileResponse:
    """A finished comparison's report.html, report.md, summary.json, plots and logs."""
    return _file(rec_id, name, console, "compare")


# (the keys a modes set takes; their values parsed as on the command line)
GridKey = Annotated[str, Field(max_length=60, json_schema_extra={"enum": list(SETTABLE)})]
GridValue = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.+-]{1,32}$")]
SWEEP_MAX_CELLS = 120  # a console sweep runs on one worker beside the loop: a small study


class SweepStart(CompareStart):
    grid: Annotated[
        dict[GridKey, Annotated[list[GridValue], Field(min_length=1, max_length=8)]],
        Field(min_length=1, max_length=3, description="a --set key → its values (≤ 3 keys)"),
    ]


@router.post(
    "/recordings/{rec_id:recid}/sweep",
    status_code=202,
    response_model=SweepStatus,
    responses=errors(400, 404, 409, 422),
)
def sweep_start(rec_id: RecId, body: SweepStart, console: ConsoleDep) -> dict[str, Any]:
    """Replay the recording's input under each preset at each point of a small grid
    (`trep sweep`, one local worker, in a process of its own); poll GET for progress,
    then open the report.  A key or value the controllers refuse: 422 naming it; more
    than SWEEP_MAX_CELLS cells: 422 (run `trep sweep` for a larger study)."""
    try:
        console.store.meta(rec_id)
    except RecordingError as exc:
        raise http_error(exc) from None
    presets = _presets(body.presets, console)
    cells = len(presets)
    for values in body.grid.values():
        cells *= len(values)
    if cells > SWEEP_MAX_CELLS:
        raise HTTPException(
            422,
            f"{cells} cells: a console sweep takes at most {SWEEP_MAX_CELLS}; run "
            "`trep sweep` for a larger study",
        )
    specs = [f"{k}={','.join(vs)}" for k, vs in body.grid.items()]

    def config(name: str, kv: list[str]) -> ControlConfig:
        arms = preset(name, console.links_u)
        return apply_overrides(ControlConfig(links_u=console.links_u, **arms), kv)

    try:  # the controllers' settings: what a sweep from the console varies
        parse_grid(specs, presets, config)
    except ConfigError as exc:
        raise HTTPException(422, str(exc)) from None
    try:
        job = console.comparisons.start(rec_id, presets, "sweep", dict(body.grid))
    except RecordingError as exc:
        raise http_error(exc) from None
    return job.status(console.store)


@router.get(
    "/recordings/{rec_id:recid}/sweep", response_model=SweepStatus, responses=errors(400, 404)
)
def sweep_status(rec_id: RecId, console: ConsoleDep) -> dict[str, Any]:
    return _status(rec_id, console, "sweep")


@router.get(
    "/recordings/{rec_id:recid}/sweep/{name}",
    response_class=FileResponse,
    responses=_files("text/html", "image/png", "application/json", "application/octet-stream"),
)
def sweep_file(rec_id: RecId, name: str, console: ConsoleDep) -> FileResponse:
    """A finished sweep's report.html, its heat maps and results.parquet."""
    return _file(rec_id, name, console, "sweep")
