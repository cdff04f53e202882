"""RFC 9457 problem details: every error the API answers is ``application/problem+json``."""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, ValidationError
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM_MEDIA_TYPE = "application/problem+json"


class FieldError(BaseModel):
    """One invalid field of a request."""

    field: str = Field(description="Dotted path of the field, e.g. 'filter.particles'.")
    pointer: str = Field(description="JSON pointer into the request, e.g. '#/filter/particles'.")
    rule: str = Field(description="The rule broken, e.g. 'greater_than'.")
    message: str


class Problem(BaseModel):
    """An RFC 9457 problem details object."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[FieldError] | None = Field(
        None, description="The invalid fields (422, 413 over budget)."
    )


class ProblemError(Exception):
    """Raise to answer with a problem."""

    def __init__(
        self,
        status: int,
        detail: str,
        *,
        type_: str = "about:blank",
        title: str | None = None,
        errors: list[FieldError] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.type = type_
        self.title = title or HTTPStatus(status).phrase
        self.errors = errors
        self.headers = headers


def problem_response(
    status: int,
    detail: str | None,
    *,
    instance: str | None = None,
    type_: str = "about:blank",
    title: str | None = None,
    errors: list[FieldError] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    """A problem+json response."""
    body = Problem(type=type_, title=title or HTTPStatus(status).phrase, status=status,
                   detail=detail, instance=instance, errors=errors)
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status,
                        media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def _pointer(loc: tuple[Any, ...] | list[Any]) -> tuple[str, str]:
    parts = [str(p) for p in loc]
    field = ""
    for part in parts:
        field += f"[{part}]" if part.isdigit() else (f".{part}" if field else part)
    return field or "body", "#/" + "/".join(p.replace("~", "~0").replace("/", "~1") for p in parts)


def _without_tags(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """Drop the tagged-union steps pydantic puts in ``loc`` (``scene.body.cube.edge_m`` is
    ``scene.body.edge_m`` in the request): a step equal to the object's ``kind``."""
    out: list[Any] = []
    current = data
    for step in loc:
        if isinstance(current, dict) and step not in current and current.get("kind") == step:
            continue
        out.append(step)
        if isinstance(current, dict):
            current = current.get(step)
        elif isinstance(current, list) and isinstance(step, int) and 0 <= step < len(current):
            current = current[step]
        else:
            current = None
    return tuple(out)


def field_errors(
    errors: list[Any], prefix: tuple[Any, ...] = (), data: Any = None
) -> list[FieldError]:
    """Pydantic ``errors()`` as field errors, naming the field path and the rule. A SpecError
    raised inside a validator (e.g. an unknown preset) names its own, deeper field. ``data``
    is the validated input (to drop tagged-union steps from the paths)."""
    out = []
    for error in errors:
        loc = tuple(error.get("loc", ()))
        if loc[:1] == ("body",):
            loc = loc[1:]
        loc = _without_tags(loc, data)
        message = str(error.get("msg", "invalid"))
        original = (error.get("ctx") or {}).get("error")
        spec_field = getattr(original, "field", None)
        if isinstance(spec_field, str):
            loc = tuple(spec_field.split("."))
            message = str(getattr(original, "message", message))
        field, pointer = _pointer(prefix + loc)
        out.append(FieldError(field=field, pointer=pointer, rule=str(error.get("type", "invalid")),
                              message=message))
    return out


def validation_problem(errors: list[FieldError], instance: str | None = None) -> JSONResponse:
    """The 422 for invalid input."""
    detail = "; ".join(f"{e.field}: {e.message}" for e in errors[:5])
    if len(errors) > 5:
        detail += f"; and {len(errors) - 5} more"
    return problem_response(422, detail, instance=instance, type_="/problems/invalid-request",
                            title="Invalid request", errors=errors)


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into problem+json."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(exc.status, exc.detail, instance=request.url.path,
                                type_=exc.type, title=exc.title, errors=exc.errors,
                                headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _request_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return validation_problem(field_errors(list(exc.errors()), data=exc.body),
                                  request.url.path)

    @app.exception_handler(ValidationError)
    async def _validation(request: Request, exc: ValidationError) -> JSONResponse:
        return validation_problem(field_errors(exc.errors()), request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else None
        return problem_response(exc.status_code, detail, instance=request.url.path,
                                headers=dict(exc.headers) if exc.headers else None)

    @app.exception_handler(sa_exc.DataError)
    async def _data(request: Request, exc: sa_exc.DataError) -> JSONResponse:
        # A value the database cannot hold (e.g. an id past 32 bits) is the client's error.
        return problem_response(422, "a value is out of the range the database can store",
                                instance=request.url.path, type_="/problems/invalid-request",
                                title="Invalid request")

    @app.exception_handler(sa_exc.OperationalError)
    @app.exception_handler(sa_exc.InternalError)  # PostgreSQL read-only (a standby, an admin)
    async def _database_down(request: Request, exc: sa_exc.DBAPIError) -> JSONResponse:
        return problem_response(503, "the database is unavailable; retry later",
                                instance=request.url.path, type_="/problems/database-unavailable",
                                headers={"Retry-After": "5"})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        return problem_response(500, "internal error; see the server log",
                                instance=request.url.path)
