"""Preview, then commit (SPEC §12): `GET/POST /api/plan`."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, ConfigDict, Field

from server.console.routers.contract import GUARD, errors
from server.console.routers.deps import ConsoleDep, SourceDep
from server.console.state import Console
from server.control.modes import presets_for
from server.errors import ConfigError
from server.ground.phantom import PredictorError
from server.ground.plan_desk import PlanError
from server.merit import followed

router = APIRouter(prefix="/api", tags=["plan"], responses=errors(*GUARD))


class PlanRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    action: Literal["preview", "commit", "cancel"]
    # preview: how far the actual tip may leave the planned path before the loop
    # aborts the plan onboard, mm
    tolerance_mm: Annotated[float, Field(ge=0.1, le=50.0, allow_inf_nan=False)] = 5.0


class PlanStatus(BaseModel):
    state: Literal["idle", "preview", "sent", "running", "done", "aborted"]
    reason: str


class PlanOut(PlanStatus):
    # [t, ee_u_x, ee_u_y, x_b, band] from the plan's start (s, m; the band's tip
    # radius in mm, None without one)
    path: list[list[float | None]]
    # singularities passed, stalls and limits met, stretches where the band is wider
    # than 2 mm ("uncertain": until, band_mm), by t
    events: list[dict[str, Any]]
    x_b_peak_mm: float | None
    duration_s: float
    frames: int
    tolerance_mm: float
    preset: str | None  # the preset the path is under (None: the modes in force)


async def _path_under(console: Console, preset: str | None) -> dict[str, Any]:
    """The plan's path on the twin under `preset` (None: the modes in force), its
    refusals as the API answers them."""
    try:
        return await asyncio.to_thread(console.plan.path, preset)
    except ConfigError as exc:  # an unknown preset, or another model's
        raise HTTPException(422, str(exc)) from None
    except (PlanError, PredictorError) as exc:
        raise HTTPException(409, str(exc)) from None


def _duration(path: np.ndarray) -> float:
    return float(path[-1, 0]) if len(path) else 0.0


@router.get("/plan/schema")
def plan_schema() -> dict:
    """PlanRequest's JSON schema: the page's tolerance field and its bounds."""
    return PlanRequest.model_json_schema()


@router.get("/plan", responses=errors(409, 422))
async def get_plan(
    console: ConsoleDep,
    preset: Annotated[str | None, Query(max_length=64, pattern=r"^[a-z0-9-]+$")] = None,
) -> PlanOut:
    """The plan in preview (or the last one sent): its path on the twin from the
    confirmed state, under the modes in force or another preset's."""
    desk = console.plan
    out: dict[str, Any] = {"path": [], "events": [], "x_b_peak_mm": None, "duration_s": 0.0}
    if desk.frames:
        got = await _path_under(console, preset)
        p = got["path"]
        # (the band's tip radius last, mm; None where the plan had no band)
        rows = np.column_stack([p[:, [0, 1, 2, 6]].round(6), (p[:, 7] * 1e3).round(4)])
        out = {
            "path": [[*r[:4], None if np.isnan(r[4]) else r[4]] for r in rows.tolist()],
            "events": got["events"],
            "x_b_peak_mm": got["x_b_peak_mm"],
            "duration_s": _duration(p),
        }
    return PlanOut(
        **desk.status(),
        **out,
        frames=len(desk.frames),
        tolerance_mm=desk.tolerance_mm,
        preset=preset,
    )


PRESET_LIST = r"^[a-z0-9-]+(,[a-z0-9-]+){0,19}$"  # up to 20 preset names, comma-separated


class PlanUnder(BaseModel):
    """The plan in preview under one preset: one row of the side-by-side table."""

    preset: str
    x_b_peak_mm: float
    duration_s: float
    tip_end: list[float]  # where the upper tip ends, [x, y] (m)
    tip_path_m: float  # both tips' travel (m)
    # the tips went somewhere (≥ a share of the longest travel, as in `trep compare`):
    # a preset that stalls has a quiet base that means nothing
    followed: bool
    events: dict[str, int]  # how many singularities passed, stalls and limits met


@router.get("/plan/compare", responses=errors(409, 422))
async def compare_plan(
    console: ConsoleDep,
    presets: Annotated[str | None, Query(max_length=600, pattern=PRESET_LIST)] = None,
) -> list[PlanUnder]:
    """The plan in preview under several presets side by side (comma-separated; the
    model's presets by default), each from the same confirmed state: to pick, say,
    the quietest before committing."""
    names = presets.split(",") if presets else list(presets_for(console.links_u))
    rows = []
    for name in dict.fromkeys(names):
        got = await _path_under(console, name)
        p = got["path"]
        counts = {k: 0 for k in ("singularity", "stall", "limit", "uncertain")}
        for e in got["events"]:
            counts[e["kind"]] += 1
        travel = float(sum(np.hypot(*np.diff(p[:, c : c + 2], axis=0).T).sum() for c in (1, 3)))
        rows.append(
            dict(
                preset=name,
                x_b_peak_mm=got["x_b_peak_mm"],
                duration_s=_duration(p),
                tip_end=p[-1, 1:3].round(6).tolist() if len(p) else [],
                tip_path_m=round(travel, 6),
                events=counts,
            )
        )
    went = followed([r["tip_path_m"] for r in rows])
    return [PlanUnder(**r, followed=f) for r, f in zip(rows, went, strict=True)]


@router.post("/plan", responses=errors(409, 422))
async def post_plan(req: PlanRequest, console: ConsoleDep, source: SourceDep) -> PlanStatus:
    """preview: the stick drives the phantom only, and its frames are the plan (from
    rest); commit: the plan goes up the link and runs onboard, aborting itself if
    the tip leaves its path by more than the tolerance or meets a limit it did not
    plan; cancel: the preview ends, or the plan under way is stopped."""
    desk = console.plan
    try:
        if req.action == "preview":
            desk.preview(req.tolerance_mm)
        elif req.action == "commit":
            await asyncio.to_thread(desk.commit)
        else:
            desk.cancel(console.who(source))
    except (PlanError, PredictorError) as exc:
        raise HTTPException(409, str(exc)) from None
    return PlanStatus(**desk.status())
