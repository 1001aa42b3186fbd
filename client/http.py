"""Typed HTTP clients of the HighwayLLM planning service (sync and async, on httpx).

``HighwayClient`` and ``AsyncHighwayClient`` have the same methods: ``decide``,
``plan``, ``safety_check``, ``healthz`` and ``readyz``. Request and response bodies
are the models of ``client.models``; a 2xx body that does not match its model raises
``ResponseInvalid``.

Connections are kept alive (one pooled ``httpx.Client`` per client object; use it as
a context manager or call ``close()``). Timeouts are httpx's four phases (connect,
read, write, pool) in seconds; see ``DEFAULT_TIMEOUT``.

Retries (``RetryPolicy``): only when the request provably never reached the server,
i.e. the connection could not be opened (``httpx.ConnectError``,
``httpx.ConnectTimeout``), with exponential backoff
``min(backoff_max_s, backoff_base_s * 2**(n-1))`` before retry ``n`` (minus up to
``jitter`` of it, at random). Nothing else is retried: not HTTP errors (4xx, 5xx,
503 included: the server answered, the caller decides), and not read or write
timeouts or broken connections, because by then the request may have been
processed; the endpoints are side-effect free, but a late answer in a lockstep
simulation is a measured fact, not something to hide.

Errors: the exception tree of ``client.errors`` (every exception the clients raise derives
from ``HighwayError``).

In-process use (no socket): pass ``transport=httpx.ASGITransport(app=app)`` to the
async client (or ``AsyncHighwayClient.for_asgi_app(app)``), or a ready
``httpx.Client`` such as Starlette's ``TestClient(app)`` to the sync one. This module
imports nothing of the project but ``client.models`` and ``client.errors``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import random
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

# The errors are re-exported: ``from client.http import HighwayError`` keeps working.
from client.errors import (
    ApiError,
    BadRequest,
    ClientError,
    ConnectionFailed,
    Forbidden,
    HighwayError,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    RequestTimeout,
    ResponseInvalid,
    ServerError,
    ServiceUnavailable,
    TransportError,
    Unauthorized,
    ValidationFailed,
    error_from_response,
)
from client.models import (
    Action,
    DecideRequest,
    DecideResponse,
    Observation,
    PlanRequest,
    PlanResponse,
    SafetyCheckRequest,
    SafetyCheckResponse,
)

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_BASE_URL", "DEFAULT_TIMEOUT", "API_KEY_HEADER",
    "RetryPolicy", "CallInfo", "Readiness", "HighwayClient", "AsyncHighwayClient",
    "HighwayError", "TransportError", "ConnectionFailed", "RequestTimeout",
    "ApiError", "ClientError", "BadRequest", "Unauthorized", "Forbidden", "NotFound",
    "PayloadTooLarge", "ValidationFailed", "RateLimited", "ServerError",
    "ServiceUnavailable", "ResponseInvalid", "error_from_response",
]

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
#: Seconds per phase. The read timeout covers a /plan answered by a local LLM on CPU.
DEFAULT_TIMEOUT = httpx.Timeout(connect=2.0, read=30.0, write=5.0, pool=5.0)
API_KEY_HEADER = "X-API-Key"

_M = TypeVar("_M", bound=BaseModel)


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class RetryPolicy:
    """Retries of requests whose connection could not be opened (see the module docstring)."""

    max_retries: int = 3  # retries after the first try; 0 disables retrying
    backoff_base_s: float = 0.1  # wait before the first retry [s]
    backoff_max_s: float = 2.0  # cap on any single wait [s]
    jitter: float = 0.1  # fraction of each wait removed at random, in [0, 1)

    def __post_init__(self) -> None:
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")
        if not (self.backoff_base_s >= 0 and self.backoff_max_s >= 0):
            raise ValueError("backoff_base_s and backoff_max_s must be >= 0 seconds")
        if not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"jitter must be in [0, 1), got {self.jitter}")

    def delay_s(self, retry: int, rng: random.Random | None = None) -> float:
        """Wait before retry number ``retry`` (1-based) [s]."""
        if retry < 1:
            raise ValueError(f"retry is 1-based, got {retry}")
        delay = min(self.backoff_max_s, self.backoff_base_s * 2.0 ** (retry - 1))
        if self.jitter:
            delay *= 1.0 - self.jitter * (rng or random).random()
        return delay


@dataclass(frozen=True)
class CallInfo:
    """What one client call cost, as the client saw it (passed to ``on_call``)."""

    endpoint: str  # e.g. "/plan"
    latency_s: float  # wall-clock time of the call, retries and backoff included [s]
    attempts: int  # connection attempts made (1 when no retry was needed)
    status_code: int | None  # None when no HTTP answer came back
    ok: bool


@dataclass(frozen=True)
class Readiness:
    """The answer of ``GET /readyz``: ``ready`` is False on 503 (not an exception)."""

    ready: bool
    status_code: int
    body: dict[str, Any] = field(default_factory=dict)


def _timeout(timeout: float | httpx.Timeout | None) -> httpx.Timeout:
    if isinstance(timeout, httpx.Timeout):
        return timeout
    if timeout is None:
        return DEFAULT_TIMEOUT
    if not timeout > 0:
        raise ValueError(f"timeout must be > 0 seconds, got {timeout}")
    return httpx.Timeout(timeout)


def _headers(api_key: str | None, headers: Mapping[str, str] | None) -> dict[str, str]:
    out = {"Accept": "application/json", "User-Agent": "highwayllm-client"}
    out.update(headers or {})
    if api_key is not None:
        if not api_key:
            raise ValueError("api_key must be a non-empty string or None")
        out[API_KEY_HEADER] = api_key
    return out


def _json_body(model: BaseModel) -> bytes:
    return model.model_dump_json(exclude_none=True).encode()


def _parse(response: httpx.Response, model: type[_M]) -> _M:
    try:
        return model.model_validate_json(response.content)
    except ValidationError as exc:
        raise ResponseInvalid(
            f"{response.request.method} {response.request.url.path}: answer is not a valid "
            f"{model.__name__}: {exc.error_count()} error(s)", response) from exc


def _json_dict(response: httpx.Response) -> dict[str, Any]:
    try:
        body = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResponseInvalid(f"{response.request.url.path}: answer is not JSON", response) from exc
    if not isinstance(body, dict):
        raise ResponseInvalid(f"{response.request.url.path}: answer is not a JSON object", response)
    return body


class _Base:
    """What both clients share: configuration, error mapping, bookkeeping."""

    def __init__(self, *, retry: RetryPolicy | None, on_call: Callable[[CallInfo], None] | None,
                 rng: random.Random | None) -> None:
        self.retry = retry or RetryPolicy()
        self._on_call = on_call
        self._rng = rng or random.Random()

    def _report(self, endpoint: str, t0: float, attempts: int, status: int | None, ok: bool) -> None:
        if self._on_call is not None:
            self._on_call(CallInfo(endpoint, time.perf_counter() - t0, attempts, status, ok))

    def _retry_or_raise(self, exc: httpx.TransportError, method: str, url: str, attempt: int) -> float:
        """The backoff before the next try, or raise the wrapped error (the caller does ``from``)."""
        if isinstance(exc, (httpx.ConnectError, httpx.ConnectTimeout)):
            if attempt <= self.retry.max_retries:
                delay = self.retry.delay_s(attempt, self._rng)
                logger.warning("%s %s: cannot connect (%s); retry %d/%d in %.3f s",
                               method, url, exc.__class__.__name__, attempt, self.retry.max_retries, delay)
                return delay
            raise ConnectionFailed(f"{method} {url}: cannot connect after {attempt} attempt(s): {exc}",
                                   method=method, url=url, attempts=attempt) from exc
        if isinstance(exc, httpx.TimeoutException):
            raise RequestTimeout(f"{method} {url}: {exc.__class__.__name__}: {exc}",
                                 method=method, url=url) from exc
        raise TransportError(f"{method} {url}: {exc.__class__.__name__}: {exc}",
                             method=method, url=url) from exc


# --------------------------------------------------------------------------- sync


class HighwayClient(_Base):
    """Synchronous client. Thread-safe as httpx.Client is; close it (or use ``with``)."""

    def __init__(
        self,
        base_url: str = DEFAULT_BASE_URL,
        *,
        api_key: str | None = None,
        timeout: float | httpx.Timeout | None = None,
        retry: RetryPolicy | None = None,
        transport: httpx.BaseTransport | None = None,
        http_client: httpx.Client | None = None,
        headers: Mapping[str, str] | None = None,
        limits: httpx.Limits | None = None,
        on_call: Callable[[CallInfo], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        rng: random.Random | None = None,
    ) -> None:
        """``http_client``: use this client (its base URL, not ``base_url``; not closed by us).
        ``transport``: e.g. ``httpx.MockTransport``. ``sleep``: backoff waits [s] (for tests)."""
        super().__init__(retry=retry, on_call=on_call, rng=rng)
        if http_client is not None and transport is not None:
            raise ValueError("pass either transport= or http_client=, not both")
        if transport is not None and not isinstance(transport, httpx.BaseTransport):
            raise ValueError(f"{type(transport).__name__} is an async transport: use AsyncHighwayClient, or pass "
                             "http_client=starlette.testclient.TestClient(app) for a synchronous in-process client")
        self._sleep = sleep
        self._owns_client = http_client is None
        if http_client is None:
            http_client = httpx.Client(base_url=base_url, timeout=_timeout(timeout), transport=transport,
                                       limits=limits or httpx.Limits(max_keepalive_connections=8,
                                                                     keepalive_expiry=30.0))
        # Sent with every request rather than set on the httpx client: one passed in stays untouched.
        self._headers = _headers(api_key, headers)
        self._http = http_client

    def __repr__(self) -> str:  # never shows the API key
        return f"HighwayClient(base_url={str(self._http.base_url)!r})"

    def __enter__(self) -> HighwayClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close the pooled connections (unless the httpx client was passed in)."""
        if self._owns_client:
            self._http.close()

    def _request(self, method: str, path: str, content: bytes | None = None,
                 *, raise_status: bool = True) -> httpx.Response:
        headers = dict(self._headers)
        if content is not None:
            headers["Content-Type"] = "application/json"
        url = str(self._http.base_url.join(path))
        t0, attempt = time.perf_counter(), 0
        while True:
            attempt += 1
            try:
                response = self._http.request(method, path, content=content, headers=headers)
                break
            except httpx.TransportError as exc:
                try:
                    delay = self._retry_or_raise(exc, method, url, attempt)
                except HighwayError:
                    self._report(path, t0, attempt, None, False)
                    raise
                self._sleep(delay)
        ok = response.is_success
        self._report(path, t0, attempt, response.status_code, ok)
        if raise_status and not ok:
            raise error_from_response(response)
        return response

    def decide(self, observation: Observation) -> DecideResponse:
        """``POST /decide``: the DQN's meta-action for ``observation``."""
        body = _json_body(DecideRequest(observation=observation))
        return _parse(self._request("POST", "/decide", body), DecideResponse)

    def plan(self, observation: Observation, action: Action | None = None) -> PlanResponse:
        """``POST /plan``: three waypoints and a reason for ``action`` (the policy's if None)."""
        body = _json_body(PlanRequest(observation=observation, action=action))
        return _parse(self._request("POST", "/plan", body), PlanResponse)

    def safety_check(self, observation: Observation, proposed_action: Action) -> SafetyCheckResponse:
        """``POST /safety-check``: whether the LLM agrees with the RL's ``proposed_action``."""
        body = _json_body(SafetyCheckRequest(observation=observation, proposed_action=proposed_action))
        return _parse(self._request("POST", "/safety-check", body), SafetyCheckResponse)

    def healthz(self) -> dict[str, Any]:
        """``GET /healthz``: liveness; raises ``ApiError`` unless 2xx."""
        return _json_dict(self._request("GET", "/healthz"))

    def readyz(self) -> Readiness:
        """``GET /readyz``: readiness; a 503 answer gives ``ready=False`` rather than raising."""
        response = self._request("GET", "/readyz", raise_status=False)
        if response.status_code not in (200, 503):
            raise error_from_response(response)
        return Readiness(response.status_code == 200, response.status_code, _json_dict(response))


# --------------------------------------------------------------------------- async


class AsyncHighwayClient(_Base):
    """Asynchronous client, same methods as ``HighwayClient``; close with ``aclose()``."""

    def __init__(
        self,
        base_url: str = DEFAULT_BASE_URL,
        *,
        api_key: str | None = None,
        timeout: float | httpx.Timeout | None = None,
        retry: RetryPolicy | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        http_client: httpx.AsyncClient | None = None,
        headers: Mapping[str, str] | None = None,
        limits: httpx.Limits | None = None,
        on_call: Callable[[CallInfo], None] | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        rng: random.Random | None = None,
    ) -> None:
        super().__init__(retry=retry, on_call=on_call, rng=rng)
        if http_client is not None and transport is not None:
            raise ValueError("pass either transport= or http_client=, not both")
        if transport is not None and not isinstance(transport, httpx.AsyncBaseTransport):
            raise ValueError(f"{type(transport).__name__} is a sync transport: use HighwayClient")
        self._sleep = sleep
        self._owns_client = http_client is None
        if http_client is None:
            http_client = httpx.AsyncClient(base_url=base_url, timeout=_timeout(timeout), transport=transport,
                                            limits=limits or httpx.Limits(max_keepalive_connections=8,
                                                                          keepalive_expiry=30.0))
        # Sent with every request rather than set on the httpx client: one passed in stays untouched.
        self._headers = _headers(api_key, headers)
        self._http = http_client

    @classmethod
    def for_asgi_app(cls, app: Any, *, base_url: str = "http://highwayllm.local",
                     **kwargs: Any) -> AsyncHighwayClient:
        """An in-process client of an ASGI ``app`` (no socket). Run the app's lifespan yourself."""
        return cls(base_url, transport=httpx.ASGITransport(app=app), **kwargs)

    def __repr__(self) -> str:
        return f"AsyncHighwayClient(base_url={str(self._http.base_url)!r})"

    async def __aenter__(self) -> AsyncHighwayClient:
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the pooled connections (unless the httpx client was passed in)."""
        if self._owns_client:
            await self._http.aclose()

    async def _request(self, method: str, path: str, content: bytes | None = None,
                       *, raise_status: bool = True) -> httpx.Response:
        headers = dict(self._headers)
        if content is not None:
            headers["Content-Type"] = "application/json"
        url = str(self._http.base_url.join(path))
        t0, attempt = time.perf_counter(), 0
        while True:
            attempt += 1
            try:
                response = await self._http.request(method, path, content=content, headers=headers)
                break
            except httpx.TransportError as exc:
                try:
                    delay = self._retry_or_raise(exc, method, url, attempt)
                except HighwayError:
                    self._report(path, t0, attempt, None, False)
                    raise
                await self._sleep(delay)
        ok = response.is_success
        self._report(path, t0, attempt, response.status_code, ok)
        if raise_status and not ok:
            raise error_from_response(response)
        return response

    async def decide(self, observation: Observation) -> DecideResponse:
        """``POST /decide``: the DQN's meta-action for ``observation``."""
        body = _json_body(DecideRequest(observation=observation))
        return _parse(await self._request("POST", "/decide", body), DecideResponse)

    async def plan(self, observation: Observation, action: Action | None = None) -> PlanResponse:
        """``POST /plan``: three waypoints and a reason for ``action`` (the policy's if None)."""
        body = _json_body(PlanRequest(observation=observation, action=action))
        return _parse(await self._request("POST", "/plan", body), PlanResponse)

    async def safety_check(self, observation: Observation, proposed_action: Action) -> SafetyCheckResponse:
        """``POST /safety-check``: whether the LLM agrees with the RL's ``proposed_action``."""
        body = _json_body(SafetyCheckRequest(observation=observation, proposed_action=proposed_action))
        return _parse(await self._request("POST", "/safety-check", body), SafetyCheckResponse)

    async def healthz(self) -> dict[str, Any]:
        """``GET /healthz``: liveness; raises ``ApiError`` unless 2xx."""
        return _json_dict(await self._request("GET", "/healthz"))

    async def readyz(self) -> Readiness:
        """``GET /readyz``: readiness; a 503 answer gives ``ready=False`` rather than raising."""
        response = await self._request("GET", "/readyz", raise_status=False)
        if response.status_code not in (200, 503):
            raise error_from_response(response)
        return Readiness(response.status_code == 200, response.status_code, _json_dict(response))
