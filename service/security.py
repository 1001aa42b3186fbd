"""Security switches: optional API key, request body size limit, CORS (off by default).

* API key: when ``Settings.api_key`` is set, the planning endpoints need the header
  ``X-API-Key`` with that value, compared in constant time (``hmac.compare_digest``).
  A missing and a wrong key get the same 401 ``{"code": "unauthorized"}``, so the
  answer does not tell which. :class:`ApiKeyMiddleware` checks it before anything reads
  the body (an anonymous client never learns the parser's or the schema's answers);
  the routers' :func:`require_api_key` checks it again and declares it in the OpenAPI
  document. ``/healthz``, ``/readyz``, ``/metrics`` and the docs stay open.
* Body size: bodies over ``max_body_bytes`` get 413 before the app reads them, whether
  the client declared a ``Content-Length`` or streams chunks.
* CORS: only when ``cors_origins`` is not empty.
"""

from __future__ import annotations

import hmac
from collections.abc import Iterable
from typing import Annotated

from fastapi import FastAPI, Request, Security
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse, Response
from fastapi.security import APIKeyHeader
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import Unauthorized, error_response

API_KEY_HEADER = "X-API-Key"

_api_key_header = APIKeyHeader(
    name=API_KEY_HEADER, auto_error=False, scheme_name="APIKey",
    description="Needed only when the server is started with HIGHWAYLLM_API_KEY set.")


async def require_api_key(request: Request,
                          supplied: Annotated[str | None, Security(_api_key_header)] = None) -> None:
    """Dependency of the protected routers: 401 unless the key matches (or auth is off)."""
    expected: bytes | None = request.app.state.api_key
    if expected is None:
        return
    given = (supplied or "").encode()
    # compare_digest runs in time independent of where the bytes differ.
    if not hmac.compare_digest(given, expected):
        raise Unauthorized("missing or invalid API key", headers={"WWW-Authenticate": "APIKey"})


def _unauthorized() -> JSONResponse:
    return error_response(401, "missing or invalid API key", "unauthorized", headers={"WWW-Authenticate": "APIKey"})


class ApiKeyMiddleware:
    """401 for ``protected`` paths (trailing slashes ignored) without the right key, before the
    body is read (pure ASGI). The same answer as :func:`require_api_key`'s, byte for byte."""

    def __init__(self, app: ASGIApp, api_key: bytes, protected: Iterable[str]) -> None:
        self.app = app
        self.api_key = api_key
        self.protected = frozenset(protected)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"].rstrip("/") in self.protected and not self._authorised(scope):
            await _unauthorized()(scope, receive, send)
            return
        await self.app(scope, receive, send)

    def _authorised(self, scope: Scope) -> bool:
        raw = next((value for name, value in scope["headers"] if name == b"x-api-key"), b"")
        # Decoded as Starlette does (latin-1), then encoded as require_api_key does: one rule for both.
        return hmac.compare_digest(raw.decode("latin-1").encode(), self.api_key)


class BodySizeLimitMiddleware:
    """Rejects request bodies over ``max_bytes`` with 413 (pure ASGI; buffers at most max_bytes)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        if max_bytes < 1:
            raise ValueError(f"max_bytes must be >= 1, got {max_bytes}")
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE"):
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            await self._reject(scope, receive, send)
            return
        # Read the (bounded) body here, then replay it: the app never sees more than max_bytes.
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            size += len(body)
            if size > self.max_bytes:
                await self._reject(scope, receive, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _reject(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = error_response(413, f"request body larger than {self.max_bytes} bytes", "payload_too_large",
                                  headers={"Connection": "close"})
        await response(scope, receive, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


class JSONCORSMiddleware(CORSMiddleware):
    """Starlette's CORS, with a rejected preflight in the ``{detail, code}`` shape (not text/plain)."""

    def preflight_response(self, request_headers: Headers) -> Response:
        response = super().preflight_response(request_headers)
        if response.status_code != 400:
            return response
        headers = {k: v for k, v in response.headers.items() if k not in ("content-length", "content-type")}
        return error_response(400, bytes(response.body).decode(), "cors_rejected", headers=headers)


def install_cors(app: FastAPI, origins: list[str]) -> None:
    """CORS for ``origins``; nothing at all when the list is empty."""
    if not origins:
        return
    app.add_middleware(JSONCORSMiddleware, allow_origins=origins, allow_methods=["GET", "POST"],
                       allow_headers=["Content-Type", API_KEY_HEADER], allow_credentials=False)
