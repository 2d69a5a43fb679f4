"""create_app(): the FastAPI application with auto-discovered routers and problem+json errors."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import importlib
import logging
import pkgutil
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match

from app.api.deps import AppState
from app.api.limits import BodySizeLimit, RateLimit
from app.api.notify import Notifier
from app.api.studio import router as studio_router
from app.db import Database
from app.errors import ApiError
from app.jobkinds import discover as discover_job_kinds
from app.settings import Settings, get_settings
from app.viewer.access import StudioAccess
from storage import queue
from storage.blobs import BlobStore
from storage.migrate import upgrade

log = logging.getLogger("studio")
PROBLEM = "application/problem+json"
API_PREFIX = "/api/v1"
VERSION = "0.1.0"
API_DESCRIPTION = (
    "The studio's REST API: bearer tokens (roles admin, coach, viewer, worker). Every error "
    "is application/problem+json (type, title, status, detail; a validation error adds "
    "errors[], one entry per refused field).")


def problem(status: int, title: str, detail: str, **extra: Any) -> JSONResponse:
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail, **extra}
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


def _message(error: dict[str, Any]) -> str:
    """pydantic's message, except for the NUL-free text patterns of app/api/schemas.py: their
    pattern is unreadable, and the reason (PostgreSQL stores no NUL) is what a caller needs."""
    pattern = str((error.get("ctx") or {}).get("pattern", ""))
    if error.get("type") == "string_pattern_mismatch" and "\\x00" in pattern:
        if "\\x1f" in pattern:
            return "must not contain control characters (NUL, tab, newline, ...)"
        return "must not contain NUL characters"
    return str(error.get("msg", ""))


def _validation_errors(exc: RequestValidationError) -> list[dict[str, Any]]:
    return [{"loc": [str(p) for p in e.get("loc", ())], "msg": _message(e),
             "type": str(e.get("type", ""))} for e in exc.errors()]


def _allowed_methods(request: Request) -> list[str]:
    """Every method some route answers on this path (Starlette's 405 names only the first
    route's, and a path such as /skills/{id} has three routes)."""
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches(request.scope)
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        resp = problem(exc.status, exc.title, exc.detail, **exc.extra)
        resp.headers.update(getattr(exc, "headers", None) or {})
        return resp

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        titles = {404: "Not Found", 405: "Method Not Allowed"}
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 400 and isinstance(exc.__cause__, ValueError) \
                and "digits" in str(exc.__cause__):
            # FastAPI's body parser: json.loads refused an integer past Python's digit limit
            detail = (f"malformed JSON body: an integer has more than "
                      f"{sys.get_int_max_str_digits()} digits")
        resp = problem(exc.status_code, titles.get(exc.status_code, "Error"), detail)
        if exc.headers:
            resp.headers.update(exc.headers)
        if exc.status_code == 405:
            resp.headers["Allow"] = ", ".join(_allowed_methods(request))
        return resp

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _validation_errors(exc)
        if errors and all(e["type"] == "json_invalid" for e in errors):
            return problem(400, "Bad Request", "malformed JSON body", errors=errors)
        parts = [f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors[:5]]
        return problem(422, "Unprocessable Entity", "; ".join(parts), errors=errors)

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        log.info("integrity error: %s", exc.orig)
        return problem(409, "Conflict", "the change conflicts with stored data "
                       "(duplicate name or a reference in use)")

    @app.exception_handler(DataError)
    async def _data(_: Request, exc: DataError) -> JSONResponse:
        log.info("data error: %s", exc.orig)
        return problem(422, "Unprocessable Entity", "a value cannot be stored (out of range "
                       "or invalid characters)")

    @app.exception_handler(OperationalError)
    async def _operational(_: Request, exc: OperationalError) -> JSONResponse:
        log.error("database unavailable: %s", exc.orig)
        return problem(503, "Service Unavailable", "the database is unavailable or busy; retry")

    @app.exception_handler(ClientDisconnect)
    async def _disconnect(_: Request, exc: ClientDisconnect) -> JSONResponse:
        return problem(400, "Bad Request", "the client disconnected before the body was sent")

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return problem(500, "Internal Server Error",
                       f"unexpected {type(exc).__name__}; the server log has the traceback")


def install_openapi(app: FastAPI) -> None:
    """The OpenAPI document (served at /api/v1/openapi.json) with the problem+json schema
    that every route's error responses refer to."""
    from fastapi.openapi.utils import get_openapi

    from app.api.schemas import Problem

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(title=app.title, version=app.version, routes=app.routes,
                              description=app.description)
            problem_schema = Problem.model_json_schema(
                ref_template="#/components/schemas/{model}")
            schemas = doc.setdefault("components", {}).setdefault("schemas", {})
            schemas.update(problem_schema.pop("$defs", {}))
            schemas["Problem"] = problem_schema
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def include_routers(app: FastAPI) -> list[str]:
    """Include every app/api/routes/<module>.py that has a module-level ``router``."""
    from app.api import routes

    names = []
    for info in sorted(pkgutil.iter_modules(routes.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"{routes.__name__}.{info.name}")
        router = getattr(mod, "router", None)
        if router is not None:
            app.include_router(router, prefix=API_PREFIX)
            names.append(info.name)
    return names


def _freeze_startup_objects() -> None:
    """Move everything imported so far out of the cyclic GC's reach. A full collection walks
    every live object; with the robot and import code loaded that took up to 170 ms, a pause
    that every in-flight request waited out (the polling p99)."""
    gc.collect()
    gc.freeze()


async def _reaper(state: AppState) -> None:
    """Requeue jobs whose lease expired even when no worker is claiming."""
    while True:
        await asyncio.sleep(state.settings.reap_interval_s)
        try:
            def reap() -> list[int]:
                with state.db.session(immediate=True) as s:
                    return queue.reap_expired(s)
            ids = await asyncio.to_thread(reap)
            if ids:
                log.warning("requeued/failed jobs with expired leases: %s", ids)
                state.notifier.notify()
        except Exception:  # keep reaping after a transient database error
            log.exception("lease reaper failed")


def create_app(settings: Settings | None = None, migrate: bool = True) -> FastAPI:
    """The studio API. Applies the migrations (unless ``migrate=False``) before serving."""
    settings = settings or get_settings()
    settings.data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    db = Database(settings.db_url)
    if migrate:
        upgrade(db.engine)
    state = AppState(settings=settings, db=db, blobs=BlobStore(settings.blob_dir),
                     job_kinds=discover_job_kinds(settings.extra_modules), notifier=Notifier())
    swept = state.blobs.sweep_tmp()
    if swept:
        log.warning("removed %s partial upload(s) left in %s by a crash", len(swept),
                    state.blobs.tmp_dir)
    from app.services.demos import sweep_frame_temporaries

    half_built = sweep_frame_temporaries(settings.frames_dir)
    if half_built:
        log.warning("removed %s half-built frame cache(s) left in %s by a crash",
                    len(half_built), settings.frames_dir)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state.notifier.bind(asyncio.get_running_loop())
        _freeze_startup_objects()
        task = asyncio.create_task(_reaper(state))
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            db.dispose()

    app = FastAPI(title="TaskNPoint Studio", version=VERSION, lifespan=lifespan,
                  docs_url="/docs", openapi_url=f"{API_PREFIX}/openapi.json",
                  description=API_DESCRIPTION)
    app.state.studio = state
    app.state.studio_access = StudioAccess(db)  # the 3D studio's sessions (app/api/studio.py)
    app.add_middleware(BodySizeLimit)
    app.add_middleware(RateLimit, per_minute=settings.rate_limit_per_min)
    install_error_handlers(app)
    install_openapi(app)
    include_routers(app)
    app.include_router(studio_router)
    return app
