"""Helpers shared by the routes: example bodies for /docs, error responses, feasibility."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

from pydantic import BaseModel

from client.models import Action, ErrorBody, Observation
from service.errors import InvalidField

T = TypeVar("T")

#: Error answers every protected POST endpoint may give (for the OpenAPI document).
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "The body could not be parsed (not decodable as JSON)."},
    401: {"model": ErrorBody, "description": "Missing or invalid X-API-Key (only when the server has a key)."},
    413: {"model": ErrorBody, "description": "Request body larger than the configured limit."},
    415: {"model": ErrorBody, "description": "The body is not uncompressed JSON (Content-Type application/json, "
                                             "no Content-Encoding)."},
    422: {"model": ErrorBody, "description": "Invalid request: `detail` lists `{field, reason, type}`."},
    503: {"model": ErrorBody, "description": "`overloaded`: the worker pool's queue is full; retry after "
                                             "`Retry-After` seconds."},
}


def openapi_examples(model: type[BaseModel]) -> dict[str, dict[str, Any]]:
    """The model's own examples as named OpenAPI examples (Swagger UI offers them to send)."""
    extra = model.model_config.get("json_schema_extra")
    examples = extra.get("examples") if isinstance(extra, dict) else None
    out: dict[str, dict[str, Any]] = {}
    for i, value in enumerate(examples if isinstance(examples, list) else []):
        action = value.get("action") or value.get("proposed_action") if isinstance(value, dict) else None
        name = f"action {action}" if action else ("policy's action" if i else "example")
        out[name] = {"summary": name, "value": value}
    return out


def check_feasible(obs: Observation, action: Action, field: str) -> None:
    """422 when ``action`` changes into a lane that does not exist."""
    if obs.lanes.target_lane(action) is not None:
        return
    lane, n = obs.lanes.ego_lane, obs.lanes.n_lanes
    if action is Action.LLC:
        raise InvalidField(field, "LLC is impossible from lane 0 (the leftmost lane): there is no lane to the left")
    raise InvalidField(field, f"RLC is impossible from lane {lane}, the rightmost of {n} lanes")


def timed(fn: Callable[..., T], *args: Any) -> tuple[T, float]:
    """``fn(*args)`` and its wall-clock time [ms]."""
    t0 = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t0) * 1000.0


def elapsed_ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0
