"""Errors of the HighwayLLM clients (``client.http``) and the mapping from a non-2xx answer.

Exception tree (every exception the clients raise derives from ``HighwayError``)::

    HighwayError
    ├── TransportError            no HTTP answer; wraps the httpx error (raise ... from exc)
    │   ├── ConnectionFailed      could not connect, after all retries (.attempts)
    │   └── RequestTimeout        read / write / pool timeout; never retried
    ├── ApiError                  the server answered non-2xx (.status_code, .code, .detail,
    │   │                         .response); the body is the service's {"detail", "code"}
    │   ├── ClientError           4xx
    │   │   ├── BadRequest        400
    │   │   ├── Unauthorized      401 (missing or wrong X-API-Key)
    │   │   ├── Forbidden         403
    │   │   ├── NotFound          404
    │   │   ├── PayloadTooLarge   413
    │   │   ├── ValidationFailed  422 (.errors: the list of {field, reason, type})
    │   │   └── RateLimited       429
    │   └── ServerError           5xx
    │       └── ServiceUnavailable  503
    └── ResponseInvalid           2xx, but the body is not the contract's model
"""

from __future__ import annotations

import json
from typing import Any

import httpx

#: Longest error detail kept from a non-JSON error body [characters].
_MAX_TEXT_DETAIL = 500


class HighwayError(Exception):
    """Base of every error raised by the HighwayLLM clients."""


class TransportError(HighwayError):
    """No HTTP answer came back; ``__cause__`` is the httpx error."""

    def __init__(self, message: str, *, method: str, url: str) -> None:
        super().__init__(message)
        self.method = method
        self.url = url


class ConnectionFailed(TransportError):
    """The connection could not be opened, after ``attempts`` tries."""

    def __init__(self, message: str, *, method: str, url: str, attempts: int) -> None:
        super().__init__(message, method=method, url=url)
        self.attempts = attempts


class RequestTimeout(TransportError):
    """Connected, but reading or writing (or waiting for a pooled connection) timed out."""


class ApiError(HighwayError):
    """The server answered with a non-2xx status.

    ``code`` and ``detail`` come from the service's error body; for a body that is not
    the service's (a proxy's HTML page, say) ``code`` is ``"http_<status>"`` and
    ``detail`` the start of the text.
    """

    def __init__(self, status_code: int, code: str, detail: Any, response: httpx.Response) -> None:
        self.status_code = status_code
        self.code = code
        self.detail = detail
        self.response = response
        super().__init__(f"{status_code} {code}: {_detail_text(detail)}")


class ClientError(ApiError):
    """4xx: the request was refused; fix it before sending it again."""


class BadRequest(ClientError):
    """400."""


class Unauthorized(ClientError):
    """401: missing or wrong API key."""


class Forbidden(ClientError):
    """403."""


class NotFound(ClientError):
    """404."""


class PayloadTooLarge(ClientError):
    """413: the body exceeds the service's request size limit."""


class ValidationFailed(ClientError):
    """422: the body is not a valid request; ``errors`` lists what to fix."""

    @property
    def errors(self) -> list[dict[str, Any]]:
        """The per-field items (the service's ``field``, ``reason``, ``type``), or [] for a text detail."""
        return [e for e in self.detail if isinstance(e, dict)] if isinstance(self.detail, list) else []


class RateLimited(ClientError):
    """429."""


class ServerError(ApiError):
    """5xx: the service failed to answer the request."""


class ServiceUnavailable(ServerError):
    """503: the service is not ready (models loading, dependency down)."""


class ResponseInvalid(HighwayError):
    """A 2xx answer whose body is not the expected model; ``__cause__`` says why."""

    def __init__(self, message: str, response: httpx.Response) -> None:
        super().__init__(message)
        self.response = response


_STATUS_ERRORS: dict[int, type[ApiError]] = {
    400: BadRequest, 401: Unauthorized, 403: Forbidden, 404: NotFound,
    413: PayloadTooLarge, 422: ValidationFailed, 429: RateLimited, 503: ServiceUnavailable,
}


def _detail_text(detail: Any) -> str:
    """One line: "field: reason; ..." for validation items, else the detail itself."""
    if not isinstance(detail, list):
        return str(detail)
    parts = []
    for e in detail:
        if not isinstance(e, dict):
            parts.append(str(e))
            continue
        # The service's items are {field, reason, type}; plain FastAPI's are {loc, msg, type}.
        where = e.get("field") or ".".join(str(p) for p in e.get("loc", ()))
        why = e.get("reason", e.get("msg", ""))
        parts.append(f"{where}: {why}" if where else str(why or e))
    return "; ".join(parts)


def error_from_response(response: httpx.Response) -> ApiError:
    """The ``ApiError`` subclass for a non-2xx response, with the server's code and detail."""
    status = response.status_code
    code, detail = f"http_{status}", None
    try:
        body = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        body = None
    if isinstance(body, dict) and ("code" in body or "detail" in body):
        code = str(body.get("code") or code)
        detail = body.get("detail")
    if detail is None:
        detail = response.text[:_MAX_TEXT_DETAIL] or response.reason_phrase
    cls = _STATUS_ERRORS.get(status) or (ServerError if status >= 500 else ClientError if status >= 400 else ApiError)
    return cls(status, code, detail, response)
