"""Dependencies: settings, database, bearer-token checks. They are ``async`` because they
never block: FastAPI then runs them on the event loop, not in the thread pool."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.problems import ProblemError
from store.db import Database
from store.settings import Settings

bearer = HTTPBearer(auto_error=False, description="MOCAP_API_TOKEN (writes) or MOCAP_READ_TOKEN.")


async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    settings: Settings = request.app.state.settings
    return settings


async def get_db(request: Request) -> Database:
    """The app's database."""
    database: Database = request.app.state.db
    return database


SettingsDep = Annotated[Settings, Depends(get_settings)]
DbDep = Annotated[Database, Depends(get_db)]
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def _matches(credentials: HTTPAuthorizationCredentials | None, *tokens: str | None) -> bool:
    if credentials is None:
        return False
    given = credentials.credentials.encode()
    return any(t is not None and hmac.compare_digest(given, t.encode()) for t in tokens)


def _unauthorized(detail: str) -> ProblemError:
    return ProblemError(401, detail, type_="/problems/unauthorized",
                        headers={"WWW-Authenticate": "Bearer"})


async def require_write(settings: SettingsDep, credentials: Credentials) -> None:
    """Writes need MOCAP_API_TOKEN when it is set."""
    if settings.api_token and not _matches(credentials, settings.api_token):
        raise _unauthorized("this server needs a bearer token (MOCAP_API_TOKEN) for writes")


async def require_read(settings: SettingsDep, credentials: Credentials) -> None:
    """Reads need MOCAP_READ_TOKEN (or the write token) when it is set."""
    if settings.read_token and not _matches(credentials, settings.read_token, settings.api_token):
        raise _unauthorized("this server needs a bearer token (MOCAP_READ_TOKEN) for reads")


Write = Depends(require_write)
Read = Depends(require_read)
