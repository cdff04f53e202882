"""The FastAPI application."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import orjson
from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api import docs, problems
from api.problems import PROBLEM_MEDIA_TYPE, Problem
from api.routers import batches, dashboard, jobs, meta, recordings, studies
from store.db import Database
from store.migrate import upgrade
from store.settings import Settings, get_settings


class BodyLimit:
    """413 problem+json for a request body over ``max_bytes`` (declared or streamed)."""

    def __init__(self, app: ASGIApp, max_bytes: int,
                 paths: dict[str, tuple[int, str]] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.paths = paths or {}
        """Paths with their own limit and its variable (uploads: ``/recordings``)."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if scope.get("path") in self.paths:
            limit, variable = self.paths[scope["path"]]
            await BodyLimit(self.app, limit, {}).limited(scope, receive, send, variable)
            return
        await self.limited(scope, receive, send, "MOCAP_MAX_BODY_BYTES")

    async def limited(self, scope: Scope, receive: Receive, send: Send, variable: str) -> None:
        """Pass the request on unless its body is over ``max_bytes``."""
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._reject(scope, send, variable)
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                break
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._reject(scope, send, variable)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _reject(self, scope: Scope, send: Send, variable: str) -> None:
        body = orjson.dumps({
            "type": "/problems/body-too-large", "title": "Content Too Large", "status": 413,
            "detail": f"the request body is over {self.max_bytes} bytes ({variable})",
            "instance": scope.get("path"),
        })
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]})
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API over ``settings.database_url``; on SQLite it migrates at startup."""
    settings = settings or get_settings()
    settings.check_secrets()
    database = Database(settings.database_url, busy_timeout_s=settings.sqlite_busy_timeout_s)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        if settings.auto_migrate and database.is_sqlite:
            upgrade(database)
        yield
        database.dispose()

    app = FastAPI(
        title="mocap-pf",
        version="0.1.0",
        summary="Particle-filter motion-capture reconstruction as a service.",
        description=(
            "Submit scene and filter specifications as jobs; workers run them; results "
            "(per-marker error series, occlusion chronograms, P(error <= r)) are stored and "
            "served. Errors are RFC 9457 problem+json."),
        lifespan=lifespan,
        docs_url=None,  # served from local assets by api.docs
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.db = database
    problems.install(app)
    app.include_router(jobs.router)
    app.include_router(batches.router)
    app.include_router(meta.router)
    app.include_router(studies.router)
    app.include_router(recordings.router)
    app.include_router(recordings.repaired_router)
    dashboard.install(app)
    docs.install(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes, paths={
        "/recordings": (settings.max_recording_bytes, "MOCAP_MAX_RECORDING_BYTES")})

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, summary=app.summary,
                                 description=app.description, routes=app.routes)
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            problem = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
            components.update(problem.pop("$defs", {}))
            components["Problem"] = problem
            problem_content = {PROBLEM_MEDIA_TYPE: {
                "schema": {"$ref": "#/components/schemas/Problem"}}}
            for path in schema.get("paths", {}).values():
                for operation in path.values():
                    responses = operation.setdefault("responses", {})
                    responses.setdefault("413", {"description": "Content Too Large",
                                                 "content": problem_content})
                    responses.setdefault("503", {"description": "The database is unavailable.",
                                                 "content": problem_content})
                    if "requestBody" in operation:
                        responses.setdefault("400", {
                            "description": "The body is not UTF-8 JSON (the detail says why "
                                           "and where).",
                            "content": problem_content})
                        responses.setdefault("415", {
                            "description": "The body is not sent as application/json.",
                            "content": problem_content})
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app
