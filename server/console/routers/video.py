"""A recording's video (SPEC §7): `POST /api/recordings/{id}/video` starts the render,
`GET` its progress, `GET /api/recordings/{id}/video.mp4` the file (ranges served)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse
from pydantic import BaseModel

from server.console.routers.contract import GUARD, errors
from server.console.routers.deps import ConsoleDep
from server.console.routers.recordings import RecId, http_error
from server.recording.store import RecordingError

router = APIRouter(prefix="/api", tags=["recordings"], responses=errors(*GUARD))


class Video(BaseModel):
    recording: str
    state: Literal["running", "done", "failed"]
    progress: float  # 0 → 1
    error: str | None
    video: str | None  # the file's address once done


@router.post(
    "/recordings/{rec_id:recid}/video",
    status_code=202,
    response_model=Video,
    responses=errors(400, 404, 409),
)
def video_start(rec_id: RecId, console: ConsoleDep) -> dict[str, object]:
    """Render the recording (the live one up to now) in the background at low priority;
    poll GET for progress.  409 while a render runs (one at a time)."""
    try:
        return console.videos.start(rec_id).status()
    except RecordingError as exc:
        raise http_error(exc) from None


@router.get("/recordings/{rec_id:recid}/video", response_model=Video, responses=errors(400, 404))
def video_status(rec_id: RecId, console: ConsoleDep) -> dict[str, object]:
    try:
        console.store.meta(rec_id)
    except RecordingError as exc:
        raise http_error(exc) from None
    job = console.videos.get(rec_id)
    if job is None:
        raise HTTPException(404, f"no video of recording {rec_id} was asked for")
    return job.status()


@router.get(
    "/recordings/{rec_id:recid}/video.mp4",
    response_class=FileResponse,
    responses={200: {"content": {"video/mp4": {}}}, **errors(400, 404)},
)
def video_file(rec_id: RecId, console: ConsoleDep) -> FileResponse:
    try:
        path = console.videos.file(rec_id)
    except (FileNotFoundError, RecordingError):
        raise HTTPException(404, f"recording {rec_id} has no finished video") from None
    return FileResponse(path, media_type="video/mp4", filename=f"{rec_id}.mp4")
