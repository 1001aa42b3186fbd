"""No input reaches a 500: random and mutated bodies (hypothesis) against the real app.

A valid body has one random spot replaced by an arbitrary JSON value (or a key removed
or added); every answer must be 200 or a 422 with the stable body. TestClient re-raises
server exceptions, so a crash anywhere fails the test with its traceback.
"""

from __future__ import annotations

import copy
import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from client.models import DecideRequest
from service.app import create_app
from service.settings import Settings

_EXTRA: Any = DecideRequest.model_config["json_schema_extra"]
BASE = _EXTRA["examples"][0]
ENDPOINTS = {"/decide": {}, "/plan": {"action": "LLC"}, "/safety-check": {"proposed_action": "RLC"}}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12) | st.sampled_from(["LLC", "RLC", "LK", "preceding", "left_alongside", ""]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


@st.composite
def mutated_bodies(draw: st.DrawFn) -> tuple[str, Any]:
    path = draw(st.sampled_from(sorted(ENDPOINTS)))
    body: Any = copy.deepcopy({**BASE, **ENDPOINTS[path]})
    spots = [p for p in _paths(body) if p]
    spot = draw(st.sampled_from(spots))
    parent: Any = body
    for key in spot[:-1]:
        parent = parent[key]
    how = draw(st.sampled_from(["replace", "delete", "add"]))
    if how == "replace":
        parent[spot[-1]] = draw(json_values)
    elif how == "delete":
        del parent[spot[-1]]
    elif isinstance(parent, dict):
        parent[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
    else:
        parent.append(draw(json_values))
    return path, body


@pytest.fixture(scope="module")
def fuzz_client(kb_dir: Path) -> Iterator[TestClient]:
    app = create_app(Settings(kb_dir=kb_dir, llm_backend="none", cache_prefix=f"fuzz-{uuid.uuid4().hex[:8]}"))
    with TestClient(app) as client:
        yield client


def _check(response: Any) -> None:
    assert response.status_code in (200, 400, 422), response.text
    if response.status_code != 200:
        body = response.json()
        assert set(body) == {"detail", "code"}
        if response.status_code == 422:
            assert all(item["field"] and item["reason"] for item in body["detail"])


@pytest.mark.slow
@settings(max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=mutated_bodies())
def test_mutated_bodies_never_crash(fuzz_client: TestClient, case: tuple[str, Any]) -> None:
    path, body = case
    _check(fuzz_client.post(path, content=json.dumps(body), headers={"Content-Type": "application/json"}))


@settings(max_examples=100, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=st.sampled_from(sorted(ENDPOINTS)), body=json_values | st.binary(max_size=64))
def test_arbitrary_bodies_never_crash(fuzz_client: TestClient, path: str, body: Any) -> None:
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    _check(fuzz_client.post(path, content=content, headers={"Content-Type": "application/json"}))
