"""Dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.console.messages import PAGE_HEADER
from server.console.state import Console


def get_console(request: Request) -> Console:
    return request.app.state.console


ConsoleDep = Annotated[Console, Depends(get_console)]


def get_source(request: Request, console: ConsoleDep) -> str:
    """Who asks: a page connected now that says which it is, else "api"."""
    raw = request.headers.get(PAGE_HEADER, "")
    return f"page {int(raw)}" if raw.isdigit() and int(raw) in console.clients else "api"


SourceDep = Annotated[str, Depends(get_source)]
