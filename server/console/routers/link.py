"""The emulated space link (SPEC §12): `GET/PUT /api/link`."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from server.console.routers.contract import GUARD, errors
from server.console.routers.deps import ConsoleDep, SourceDep
from server.ground.link import LinkConfig

router = APIRouter(prefix="/api", tags=["link"], responses=errors(*GUARD))


@router.get("/link")
def get_link(console: ConsoleDep) -> LinkConfig:
    return console.link.cfg


@router.get("/link/schema")
def link_schema() -> dict:
    """LinkConfig's JSON schema: the page's form and its bounds come from it."""
    return LinkConfig.model_json_schema()


@router.put("/link", responses=errors(409, 422))
def put_link(cfg: LinkConfig, console: ConsoleDep, source: SourceDep) -> LinkConfig:
    """A new link, while nobody drives (a delay changing under a moving arm would
    bunch or stretch the commands in flight)."""
    try:
        console.set_link(cfg, source)
    except RuntimeError as exc:
        raise HTTPException(409, str(exc)) from None
    return console.link.cfg
