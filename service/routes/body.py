"""The JSON body of the planning endpoints, parsed once and strictly: :class:`JSONRoute`.

Only uncompressed ``application/json`` is read; anything else is a 415.

FastAPI parses a body with ``json.loads``, where the last of two equal keys wins
silently (``{"vx_mps": NaN, "vx_mps": 30.0}`` was a 200). :class:`JSONRoute` parses it
first, rejecting duplicate keys with a 422 that names the field, and hands the parsed
value on to FastAPI (Starlette's ``Request.json`` cache), so the body is parsed once.
Bodies that do not parse are left to FastAPI, whose answers (422 ``json_invalid``, 400)
are unchanged. The same pass counts the object keys: a body with more than
:data:`MAX_BODY_KEYS` is a 422 before pydantic, which would build one error per extra key.
"""

from __future__ import annotations

import email.message
import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.routing import APIRoute

from service.errors import InvalidField, UnsupportedMediaType

#: Most object keys a body may hold, nesting included. The largest valid request has 72 (2 of
#: the request, 4 of the observation, 8 of the ego, 7 for each of 8 neighbours, 2 of the lanes);
#: pydantic builds one error per extra key: a body of 7,700 took 33 ms of event loop (mean; 2.5 ms
#: when refused here).
MAX_BODY_KEYS = 256


class _Duplicated(dict[str, Any]):
    """A JSON object that named ``duplicate`` more than once (the last value kept, as json does)."""

    duplicate: str


class _TooManyKeys(Exception):
    """Raised by :class:`_Objects` to stop the parse at the key bound."""


class _Objects:
    """``json.loads``'s object hook: counts the keys and marks the objects that repeat one."""

    def __init__(self) -> None:
        self.keys = 0
        self.marked: list[_Duplicated] = []

    def __call__(self, pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        """A plain dict, or a :class:`_Duplicated` also put in ``marked``."""
        self.keys += len(pairs)
        if self.keys > MAX_BODY_KEYS:
            raise _TooManyKeys
        obj = dict(pairs)
        if len(obj) == len(pairs):
            return obj
        dup = _Duplicated(obj)
        seen: set[str] = set()
        for k, _ in pairs:  # the first key seen twice (there is one: fewer keys than pairs)
            if k in seen:
                dup.duplicate = k
                break
            seen.add(k)
        self.marked.append(dup)
        return dup


def _duplicate_path(value: Any, path: tuple[str, ...] = ()) -> str | None:
    """``observation.ego.vx_mps`` for the first duplicated key in ``value``, or None."""
    if isinstance(value, _Duplicated):
        return ".".join((*path, value.duplicate))
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        if isinstance(item, dict | list) and (found := _duplicate_path(item, (*path, str(key)))) is not None:
            return found
    return None


def is_json(content_type: str | None) -> bool:
    """True for ``application/json`` and ``application/*+json`` (parameters ignored), as FastAPI decides."""
    if not content_type:
        return False
    message = email.message.Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (subtype == "json" or subtype.endswith("+json"))


async def parse_json_body(request: Request) -> None:
    """Parse a JSON body once, duplicate keys and more than :data:`MAX_BODY_KEYS` keys refused (422);
    leave a body that does not parse to FastAPI.

    A compressed body, or a body that is not ``application/json``, is a 415 (FastAPI answered 400
    "error parsing the body" and 422 "valid dictionary")."""
    if request.headers.get("content-encoding", "identity").strip().lower() not in ("", "identity"):
        raise UnsupportedMediaType("Content-Encoding is not supported: send the body uncompressed")
    body = await request.body()
    if not body:
        return  # FastAPI says which fields are required
    if not is_json(request.headers.get("content-type")):
        raise UnsupportedMediaType("the body must be JSON, sent with Content-Type: application/json")
    objects = _Objects()
    try:
        parsed = json.loads(body, object_pairs_hook=objects)
    except _TooManyKeys:
        raise InvalidField("body", f"more than {MAX_BODY_KEYS} object keys: no valid request has that many",
                           type_="too_many_keys") from None
    except (ValueError, RecursionError):  # FastAPI parses it again and answers 422 json_invalid / 400
        return
    if objects.marked:  # only then walk the value for the path
        raise InvalidField(_duplicate_path(parsed) or objects.marked[0].duplicate,
                           "duplicate key: the JSON object names it more than once", type_="duplicate_key")
    request._json = parsed  # Starlette's cache, read by FastAPI's request.json(): no second parse


class JSONRoute(APIRoute):
    """An ``APIRoute`` whose JSON body goes through :func:`parse_json_body` first."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict(request: Request) -> Response:
            await parse_json_body(request)
            return await handler(request)

        return strict
