"""The calibration run (SPEC §14): `POST /api/calibration` start, abort or use;
`GET /api/calibration` its state, progress and result."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict

from server.console.routers.contract import GUARD, errors
from server.console.routers.deps import ConsoleDep
from server.errors import ConfigError

router = APIRouter(prefix="/api", tags=["calibration"], responses=errors(*GUARD))


class CalibrationRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    action: Literal["start", "abort", "use"]


class CalibrationStatus(BaseModel):
    state: Literal["idle", "running", "fitting", "done", "failed"]
    progress: float  # 0 → 1: the run, then the fit
    reason: str  # why it failed, or ""
    recording: str | None  # the run's recording
    duration_s: float  # of the run
    folder: str | None  # the fitted files (model.xml, calibration.toml, report.html)
    # trep identify's JSON once done: per parameter value, lo, hi, nominal, identifiable
    result: dict[str, Any] | None
    # the fit watched live: raised, windows held, residual per signal over 10 s (m, rad;
    # null until 5 s are held) and the threshold (3 x each sensor's noise)
    fit: dict[str, Any]


@router.get("/calibration")
def get_calibration(console: ConsoleDep) -> CalibrationStatus:
    return CalibrationStatus(**console.calibration.status(), fit=console.fit_watch.status())


@router.post("/calibration", responses=errors(409))
async def post_calibration(req: CalibrationRequest, console: ConsoleDep) -> CalibrationStatus:
    """start: the scripted excitation through the loop, only while nobody drives, no
    replay runs and no e-stop is on; abort: the run or its fit ends (the recording is
    kept); use: the control process restarts on the fitted files (only at rest)."""
    desk = console.calibration
    try:
        if req.action == "start":
            desk.start()
        elif req.action == "abort":
            await desk.abort()
        else:
            desk.use()
    except ConfigError as exc:
        raise HTTPException(409, str(exc)) from None
    return CalibrationStatus(**desk.status(), fit=console.fit_watch.status())
