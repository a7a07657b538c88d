"""The FastAPI application: API, websocket, the console page and the 3D view."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from server.console.auth import Guard
from server.console.routers import api, recordings, studies, view, ws
from server.console.routers import calibration as calibration_api
from server.console.routers import link as link_api
from server.console.routers import plan as plan_api
from server.console.routers import training as training_api
from server.console.routers import video as video_api
from server.console.routers.contract import WHY
from server.console.settings import Settings
from server.console.state import Console
from server.control.modes import PRESETS, presets_for
from server.errors import error_list
from server.training.live import TrainingParts

log = logging.getLogger(__name__)

WEB = Path(__file__).resolve().parents[2] / "web"


def _lifespan(settings: Settings, scene: bool, training: TrainingParts | None):
    """Start-up and shut-down of one console: recorder, control process (started and
    seen ticking before the server answers), 3D view, telemetry."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        console = Console(settings, training)
        app.state.console = console
        console.recorder.start()
        console.control.start()
        try:
            if scene:  # (the 3D view's server starts while the control process comes up)
                from server.console.scene import Scene

                arms = settings.arms
                console.scene = Scene(
                    settings.viser_host,
                    settings.viser_port,
                    console.telemetry,
                    limits=lambda: console.config.limits,
                    targets=console.training.drawn,
                    chains={"u": arms.upper, "l": arms.lower},
                )
            if not await asyncio.to_thread(console.control.wait_running):
                raise RuntimeError("the control process did not start; see the log above")
        except BaseException:  # the view or the control process failed: nothing left running
            if console.scene is not None:
                console.scene.close()
            console.phantom.close()
            console.control.close()
            console.recorder.close()
            raise
        fox = None
        if settings.foxglove is not None:
            from server.console.foxglove_live import FoxgloveLive

            host, port = settings.foxglove_address
            tls = None
            if settings.tls_cert is not None and settings.tls_key is not None:
                tls = (settings.tls_cert.read_bytes(), settings.tls_key.read_bytes())
            fox = FoxgloveLive(
                host,
                port,
                console.telemetry,
                console.notices,
                tls=tls,
                targets=console.training.drawn,
            ).start()
            console.foxglove = fox
        task = asyncio.create_task(console.broadcast())
        pump = asyncio.create_task(console.link.run())  # the uplink (SPEC §12)
        console.phantom.start()
        if settings.max_lifetime_s > 0:
            loop = asyncio.get_running_loop()
            loop.call_later(settings.max_lifetime_s, os.kill, os.getpid(), signal.SIGTERM)
        log.info(
            "console ready at %s://%s:%d/ (3D view on port %d)",
            settings.scheme,
            settings.host,
            settings.port,
            settings.viser_port,
        )
        try:
            yield
        finally:
            task.cancel()
            pump.cancel()
            await console.stop_replay("the console stopping")
            console.comparisons.close()
            console.videos.close()
            if console.scene is not None:
                console.scene.close()
            if fox is not None:
                fox.close()
            console.phantom.close()
            console.control.close()
            console.recorder.close()
            console.training.close()

    return lifespan


def create_app(
    settings: Settings, *, scene: bool = True, training: TrainingParts | None = None
) -> FastAPI:
    """The console's app; `training` (tasks and database, opened by `trep serve` before
    it starts, so a bad one exits there) or opened at start-up."""
    app = FastAPI(
        title="TREP operator console",
        version="0.1.0",
        lifespan=_lifespan(settings, scene, training),
        docs_url=None,
        redoc_url=None,
    )

    @app.exception_handler(RequestValidationError)
    async def bad_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, and fails (500) on a body that is
        # not UTF-8; say what is wrong and where, never repeat the input.
        return JSONResponse({"detail": error_list(exc, most=10)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:  # every method of the path, not of one route only
            allowed: set[str] = set()
            for route in _routes(app.routes):
                match, _ = route.matches({**request.scope, "method": "GET"})
                methods = getattr(route, "methods", None)
                if match != Match.NONE and methods:
                    allowed |= set(methods)
            if allowed:
                headers["Allow"] = ", ".join(sorted(allowed))
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=headers)

    app.include_router(api.router)
    app.include_router(link_api.router)
    app.include_router(plan_api.router)
    app.include_router(calibration_api.router)
    app.include_router(video_api.router)
    app.include_router(recordings.router)
    app.include_router(studies.router)
    app.include_router(training_api.router)
    app.include_router(ws.router)
    app.include_router(view.router)
    app.add_middleware(Guard, token=settings.token, secure=settings.tls)
    app.mount("/static", StaticFiles(directory=WEB), name="static")

    offered = list(presets_for(settings.links_u))
    app.openapi = lambda: _contract(app, offered)  # type: ignore[method-assign]

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(WEB / "index.html")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        # Swagger UI from our own copy: the console works offline (no CDN).
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="TREP console API",
            swagger_js_url="/static/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/vendor/swagger-ui/favicon-32x32.png",
        )

    return app


def _contract(app: FastAPI, presets: list[str]) -> dict:
    """FastAPI's document, made to say what the server sends: every 422 is our `Invalid`
    body (not FastAPI's, which this server never sends; routes list it through
    contract.errors(422), so its schema is in the document), a 405 names its Allow,
    and a preset is one of the presets of the model this server drives."""
    if app.openapi_schema:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    doc = _offering(get_openapi(title=app.title, version=app.version, routes=app.routes), presets)
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    schemas.pop("HTTPValidationError", None)
    schemas.pop("ValidationError", None)
    invalid = {"$ref": "#/components/schemas/Invalid"}
    for ops in doc["paths"].values():
        for op in ops.values():
            responses = op.get("responses", {})
            if "422" in responses:
                responses["422"]["content"] = {"application/json": {"schema": invalid}}
                responses["422"]["description"] = WHY[422]
            if "405" in responses:
                responses["405"]["headers"] = {
                    "Allow": {"schema": {"type": "string"}, "description": "the methods allowed"}
                }
    app.openapi_schema = doc
    return doc


def _offering(node: Any, presets: list[str]) -> Any:
    """The document with every enum of all presets cut to those this server offers."""
    if isinstance(node, dict):
        if node.get("enum") == list(PRESETS):
            node = {**node, "enum": presets}
        return {k: _offering(v, presets) for k, v in node.items()}
    if isinstance(node, list):
        return [_offering(v, presets) for v in node]
    return node


def _routes(routes) -> list:
    """Every route, those of included routers too."""
    out = []
    for r in routes:
        inner = getattr(r, "original_router", None)
        out.extend(_routes(inner.routes) if inner is not None else [r])
    return out
