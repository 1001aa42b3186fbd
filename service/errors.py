"""Errors of the HTTP layer and the one place that turns them into responses.

Every non-2xx answer has the stable body ``{"detail": ..., "code": ...}``
(:class:`client.models.ErrorBody`):

* domain errors (:class:`ServiceError` and its subclasses) -> their status and code;
* request validation errors -> 422, code ``validation_error``, ``detail`` a list of
  ``{"field": "observation.ego.vx_mps", "reason": "...", "type": "..."}``;
* HTTP errors raised by routing (404, 405) -> their status, code ``not_found`` etc.;
* an answer that fails its own model (a non-finite number, which pydantic would write as
  ``null``) -> 500, code ``invalid_response``, the failed fields logged;
* anything else -> 500, code ``internal_error``, a generic detail and no traceback
  (the traceback goes to the log).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError, ResponseValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger(__name__)

_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 406: "not_acceptable", 413: "payload_too_large",
               415: "unsupported_media_type", 429: "too_many_requests", 503: "unavailable"}


class ServiceError(Exception):
    """A domain error with an HTTP status and a stable machine-readable code."""

    status_code: int = 400
    code: str = "bad_request"

    def __init__(self, detail: str | list[dict[str, Any]], *, code: str | None = None,
                 status_code: int | None = None, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail if isinstance(detail, str) else code or self.code)
        self.detail = detail
        if code is not None:
            self.code = code
        if status_code is not None:
            self.status_code = status_code
        self.headers = headers


class Unauthorized(ServiceError):
    """Missing or wrong API key (the two are not told apart)."""

    status_code = 401
    code = "unauthorized"


class UnsupportedMediaType(ServiceError):
    """A body in a content type or encoding the endpoint does not read (only uncompressed JSON)."""

    status_code = 415
    code = "unsupported_media_type"


class InvalidField(ServiceError):
    """A semantically invalid request field: a 422 shaped like a validation error."""

    status_code = 422
    code = "validation_error"

    def __init__(self, field: str, reason: str, *, type_: str = "value_error") -> None:
        super().__init__([{"field": field, "reason": reason, "type": type_}])


class Unavailable(ServiceError):
    """A part the request needs is down (e.g. the LLM server of the openai backend)."""

    status_code = 503
    code = "unavailable"


def error_body(detail: str | list[dict[str, Any]], code: str) -> dict[str, Any]:
    return {"detail": detail, "code": code}


def error_response(status_code: int, detail: str | list[dict[str, Any]], code: str,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(error_body(detail, code), status_code=status_code, headers=headers)


#: A 422 names at most this many errors, and a field name at most this many characters: a body of
#: thousands of unknown keys (or one 60 KB key) must not buy a response of hundreds of KB.
MAX_VALIDATION_ITEMS = 20
MAX_FIELD_CHARS = 120


def _short(text: str) -> str:
    return text if len(text) <= MAX_FIELD_CHARS else text[:MAX_FIELD_CHARS - 1] + "…"


def validation_items(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """pydantic errors -> ``[{field, reason, type}]`` with the ``body`` prefix dropped; at most
    ``MAX_VALIDATION_ITEMS`` of them (then one item that counts the rest), field names shortened
    to ``MAX_FIELD_CHARS``."""
    items = []
    for err in errors[:MAX_VALIDATION_ITEMS]:
        loc = [str(p) for p in err.get("loc", ())]
        if loc and loc[0] in ("body", "query", "path", "header"):
            where = loc[0]
            loc = loc[1:]
        else:
            where = "body"
        reason = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
        if err.get("type") == "json_invalid":
            # FastAPI puts the character offset in loc: name the body and say where and why instead.
            at = f" at character {loc[0]}" if loc else ""
            why = (err.get("ctx") or {}).get("error")
            reason = f"the body is not valid JSON{at}" + (f": {why}" if why else "")
            loc = []
        items.append({"field": _short(".".join(loc) or where), "reason": _short(reason),
                      "type": str(err.get("type", "value_error"))})
    if len(errors) > MAX_VALIDATION_ITEMS:
        items.append({"field": "body", "reason": f"and {len(errors) - MAX_VALIDATION_ITEMS} more errors",
                      "type": "too_many_errors"})
    return items


async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
    return error_response(exc.status_code, exc.detail, exc.code, exc.headers)


async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    return error_response(422, validation_items(exc.errors()), "validation_error")


async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
    code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
    detail = exc.detail if isinstance(exc.detail, str) else code
    return error_response(exc.status_code, detail, code, getattr(exc, "headers", None))


async def _invalid_answer(request: Request, exc: ValidationError | ResponseValidationError) -> JSONResponse:
    # Request bodies fail as RequestValidationError: this is a model the service built itself.
    # Handled here (not by the catch-all) so the connection stays open, as for any other answer.
    errors = exc.errors()
    fields = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors[:MAX_VALIDATION_ITEMS])
    log.error("%s %s: the answer fails its own model (%d errors): %s", request.method, request.url.path,
              len(errors), fields)
    return error_response(500, "internal error: the service built an invalid answer", "invalid_response")


async def _unexpected_error(request: Request, exc: Exception) -> JSONResponse:
    # Logged with its traceback; the client gets a generic body and never the trace.
    log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return error_response(500, "internal error", "internal_error")


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers above on ``app``."""
    # Starlette types handlers as (Request, Exception); each is registered for its own type.
    app.add_exception_handler(ServiceError, _service_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    app.add_exception_handler(ValidationError, _invalid_answer)  # type: ignore[arg-type]
    app.add_exception_handler(ResponseValidationError, _invalid_answer)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _unexpected_error)
