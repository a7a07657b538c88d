"""HTTP API (SPEC §6): health, state, modes, e-stop, reset, control process."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, ConfigDict, Field

from server.console.notices import Notice
from server.console.routers.contract import (
    GUARD,
    SETTABLE,
    Health,
    ModesOut,
    PresetName,
    Restarted,
    State,
    Status,
    Timing,
    ViewOut,
    errors,
)
from server.console.routers.deps import ConsoleDep, SourceDep
from server.control.config import ControlConfig, Posture
from server.control.exchange import HIST_LATE, HIST_TICK, HIST_WORK
from server.control.modes import PRESET_HELP, PRESETS, presets_for
from server.errors import ConfigError
from server.plant.base import DIAG_FIELDS, fault_text
from server.signals import STATE_COLUMNS

router = APIRouter(prefix="/api", tags=["console"], responses=errors(*GUARD))


class ModesUpdate(BaseModel):
    """A preset and/or settings by dotted key, e.g. {"set": {"sc.b_mode": "tracking"}}."""

    model_config = ConfigDict(extra="forbid", strict=True)  # no lax coercion of a body

    # one of the presets (checked by the server, which names them on a refusal)
    preset: Annotated[str, Field(json_schema_extra={"enum": list(PRESETS)})] | None = None
    # settings by their dotted keys: the document gives each one's type and bounds, as
    # ControlConfig declares them (links_u is the model's: not settable); combinations
    # are the controllers' to judge (a refusal is a 422 with the reason)
    set: Annotated[
        dict[str, Any],
        Field(
            max_length=64,
            json_schema_extra={
                "propertyNames": {"enum": list(SETTABLE)},
                "properties": SETTABLE,
                "additionalProperties": False,
            },
        ),
    ] = {}


@router.get("/health", response_model=Health)
def health(console: ConsoleDep) -> dict[str, Any]:
    snap = console.control.snapshot()
    status = snap["status"] if snap else {}
    running = console.control.running()
    rec = console.recorder.status()
    return {
        "status": "ok"
        if running and not status.get("plant_fault") and not rec["error"] and not rec["lost_ticks"]
        else "degraded",
        "control": {
            "running": running,
            "process_alive": console.control.process_alive(),
            "pid": console.control.pid,
            "starts": console.control.starts,
            "loop_hz": status.get("loop_hz"),
            "overruns": status.get("overruns"),
            "tick_p99_us": status.get("tick_p99_us"),
            "stopped": status.get("stopped"),
        },
        "recording": rec,
        "replay": console.replay_status(),
        "phantom": console.phantom.status(),  # the predictive display (SPEC §12)
        "plant": console.settings.plant,
        "plant_status": {k: status.get(k) for k in DIAG_FIELDS}
        | {
            "fault": fault_text(
                int(status.get("plant_fault") or 0), int(status.get("fault_joint") or 0)
            )
            if status.get("plant_fault")
            else None
        },
        "viser_port": console.settings.viser_port,
        "clients": len(console.clients),
    }


@router.get("/loop/timing", response_model=Timing)
def loop_timing(console: ConsoleDep) -> dict[str, Any]:
    """Every tick since the control process started, as histograms in 1 µs bins
    (nonzero bins only, `{µs: count}`; the last bin holds everything longer): the
    tick (plant read → controllers → limits → plant write), the start lateness
    against the absolute deadline, and the period's whole work (the server's
    requests and input, then the tick).  Two readings differenced give exact
    percentiles over every tick of a window."""
    hist = console.control.ex.hist.copy()

    def sparse(row: np.ndarray) -> dict[int, int]:
        return {int(i): int(row[i]) for i in np.flatnonzero(row)}

    return {
        "bin_us": 1,
        "bins": int(hist.shape[1]),
        "tick": sparse(hist[HIST_TICK]),
        "late": sparse(hist[HIST_LATE]),
        "work": sparse(hist[HIST_WORK]),
    }


@router.get("/state", response_model=State, responses=errors(503))
def state(console: ConsoleDep) -> dict[str, Any]:
    """Latest telemetry: the SPEC §8.2 names at the top level, loop status under 'status'."""
    msg = console.telemetry()
    if msg is None or msg.state is None:
        raise HTTPException(
            503, "the control process has not produced a state yet; check /api/health"
        )
    return {**msg.state, "status": msg.status}


@router.get("/events", responses=errors(422))
def events(console: ConsoleDep, after: Annotated[int, Query(ge=0, le=2**53)] = 0) -> list[Notice]:
    """The event log, oldest first: what the recording holds (e-stops, resets, mode
    changes, lease changes, faults, sign re-takes, stalls, limits naming the joint,
    input stalls), each with a sentence; `after` skips those already seen."""
    return console.notices.after(after)


@router.get("/columns")
def columns() -> list[str]:
    return list(STATE_COLUMNS)


@router.get("/presets")
def presets(console: ConsoleDep) -> dict[PresetName, str]:
    """The presets of the model being driven, with what each does."""
    return {name: PRESET_HELP[name] for name in presets_for(console.links_u)}


@router.get("/modes", response_model=ModesOut)
def get_modes(console: ConsoleDep) -> dict[str, Any]:
    return console.modes()


@router.get("/modes/schema")
def modes_schema() -> dict[str, Any]:
    """The JSON schema of the modes' configuration (what `PUT /api/modes` `set` keys
    address): each field's type, bounds and default, as the controllers declare them.
    The page's form takes its bounds from here."""
    return ControlConfig.model_json_schema()


@router.put("/modes", response_model=ModesOut, responses=errors(422))
async def put_modes(update: ModesUpdate, console: ConsoleDep, source: SourceDep) -> dict[str, Any]:
    try:
        return await console.change_modes(update.preset, update.set, source=source)
    except ConfigError as exc:
        raise HTTPException(422, str(exc)) from None


class ViewUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # no lax coercion of a body

    magnification: Annotated[float, Field(ge=1.0, le=1000.0, allow_inf_nan=False)]


@router.put("/view", responses=errors(422))
def put_view(update: ViewUpdate, console: ConsoleDep) -> ViewOut:
    """3D view settings (the view itself is view-only: its controls live in the console)."""
    if console.scene is not None:
        console.scene.magnification = update.magnification
    return ViewOut(magnification=update.magnification)


@router.post("/estop")
def estop(console: ConsoleDep, source: SourceDep) -> Status:
    console.estop(source)
    return Status(status="emergency stop requested; POST /api/reset to resume")


@router.post("/reset")
def reset(console: ConsoleDep, source: SourceDep, posture: Posture = "home") -> Status:
    """The e-stop lifted; the arms travel home (stretched: the paper's start, exactly
    singular) or to the bent "ready" posture (`?posture=ready`)."""
    console.reset(source, posture)
    return Status(
        status=f"reset: e-stop lifted; the arms travel to {posture} (status.home_progress)"
    )


@router.post("/control/restart", response_model=Restarted, responses=errors(500))
def restart(console: ConsoleDep) -> dict[str, Any]:
    console.control.restart()
    ok = console.control.wait_running()
    if not ok:
        raise HTTPException(500, "the control process did not start; see the server log")
    return {"status": "control process restarted", "pid": console.control.pid}
