"""Request bodies are JSON: a body that is not (wrong content type, not UTF-8, malformed,
nested too deeply) is a problem+json that says why, before any field is validated."""

from __future__ import annotations

import email.message
import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.routing import APIRoute

from api.problems import ProblemError

JSON_MEDIA_TYPE = "application/json"
MALFORMED_TYPE = "/problems/malformed-body"


def is_json_media_type(content_type: str | None) -> bool:
    """``application/json`` or ``application/*+json`` (parameters such as charset aside)."""
    if not content_type:
        return False
    message = email.message.Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json"))


def _malformed(detail: str) -> ProblemError:
    return ProblemError(400, detail, type_=MALFORMED_TYPE, title="Malformed request body")


def _line_column(data: bytes, offset: int) -> tuple[int, int]:
    line = data.count(b"\n", 0, offset) + 1
    return line, offset - (data.rfind(b"\n", 0, offset) + 1) + 1


def parse_json_body(body: bytes, content_type: str | None) -> Any:
    """The JSON value of a request body, or the ProblemError that says why there is none:
    415 for a content type other than JSON, 400 for a body that is not UTF-8, not valid
    JSON, or nested deeper than the parser allows (about a thousand levels)."""
    if not is_json_media_type(content_type):
        given = f"got {content_type!r}" if content_type else "no Content-Type was sent"
        raise ProblemError(415, f"the request body must be JSON: send Content-Type: "
                           f"{JSON_MEDIA_TYPE} ({given})", type_="/problems/unsupported-media-type",
                           headers={"Accept-Post": JSON_MEDIA_TYPE})
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as error:
        line, column = _line_column(body, error.start)
        raise _malformed(
            f"request body is not UTF-8: byte 0x{body[error.start]:02x} ({error.reason}) at "
            f"line {line} column {column}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise _malformed(f"request body is not valid JSON: {error.msg} at line {error.lineno} "
                         f"column {error.colno}") from None
    except RecursionError:
        raise _malformed("request body is nested too deeply: its arrays and objects go "
                         "deeper than the parser allows (about 1000 levels)") from None
    except ValueError as error:  # e.g. an integer with more digits than Python converts
        reason = str(error).split(":")[0]  # not the server-side advice that follows
        raise _malformed(f"request body cannot be read as JSON: {reason}") from None


class JsonBodyRoute(APIRoute):
    """A route whose JSON body is parsed by ``parse_json_body`` (clear problems) before
    FastAPI validates it."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if self.body_field is None:
            return handler

        async def parsed_first(request: Request) -> Response:
            body = await request.body()
            if body:
                # Request.json() returns this cached value: FastAPI does not parse again.
                request._json = parse_json_body(body, request.headers.get("content-type"))
            return await handler(request)

        return parsed_first
