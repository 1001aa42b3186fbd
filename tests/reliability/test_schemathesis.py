"""Property-based tests of the whole API from its own OpenAPI document (schemathesis).

Every operation of ``/openapi.json`` gets generated cases, valid and invalid (and, for the
POST endpoints, valid ones repaired to meet the cross-field rules the schema cannot state); each
response must not be a server error, must have a documented status code and content
type, and must match the documented schema.  The app runs in-process (ASGI) with the
``none`` LLM backend, the session knowledge base and Redis on 6379 (a key prefix of its
own); the number of cases generated is printed in the run's summary.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode, checks

from tests.reliability.conftest import REDIS_6379_URL
from tests.reliability.counts import count

pytestmark = pytest.mark.slow

#: Examples per operation: enough to hit every field with NaN / bools / strings / ranges,
#: small enough for a few minutes on 2 shared cores.
MAX_EXAMPLES = 60

#: Not positive_data_acceptance: cross-field rules of the contract (lane widths 2-6 m, the ego's
#: lane exists, one vehicle per slot) are model validators the JSON schema cannot express, so a
#: schema-valid body may rightly be a 422.
CHECKS = [checks.not_a_server_error, checks.status_code_conformance, checks.content_type_conformance,
          checks.response_schema_conformance, checks.response_headers_conformance,
          checks.negative_data_rejection]


@pytest.fixture(scope="module")
def api_schema(kb_dir: Path) -> Iterator[schemathesis.BaseSchema]:
    from service.app import build_services, create_app
    from service.settings import Settings

    settings_ = Settings(kb_dir=kb_dir, llm_backend="none", redis_url=REDIS_6379_URL,
                         cache_prefix=f"schemathesis-{uuid.uuid4().hex[:8]}")
    app = create_app(settings_)
    # What the lifespan does, done once here: schemathesis' ASGI transport does not run lifespans.
    services = build_services(settings_, app.state.metrics)
    app.state.services = services
    try:
        yield schemathesis.openapi.from_asgi("/openapi.json", app)
    finally:
        services.close()


#: Every operation of the document (a test below fails when one is added and not listed).
OPERATIONS: tuple[str, ...] = ("POST /decide", "POST /plan", "POST /safety-check", "GET /healthz", "GET /readyz",
                               "GET /metrics")
#: Operations with a request body also get invalid (negative) cases.
WITH_BODY: tuple[str, ...] = OPERATIONS[:3]

CASES = [pytest.param(op, GenerationMode.POSITIVE, False, id=f"{op}-positive") for op in OPERATIONS] + [
    pytest.param(op, GenerationMode.NEGATIVE, False, id=f"{op}-negative") for op in WITH_BODY] + [
    pytest.param(op, GenerationMode.POSITIVE, True, id=f"{op}-positive-repaired") for op in WITH_BODY]


def repair(case: schemathesis.Case) -> schemathesis.Case:
    """Make a generated body satisfy the cross-field rules the schema cannot say (see CHECKS).

    Lane markings become evenly spaced 3.75 m lanes (as many as generated), the ego lane one
    of them with the ego at its centre, one vehicle per slot, placed where its slot says (the lane's
    centre, 70 m ahead, behind or level: beyond any two half lengths; a side slot without a lane is
    dropped); so most cases reach the planner and its 200 answers are checked against the response
    schema too.
    """
    obs = case.body.get("observation") if isinstance(case.body, dict) else None
    if isinstance(obs, dict):
        lanes = obs.get("lanes")
        if isinstance(lanes, dict) and isinstance(lanes.get("markings_y_m"), list):
            n = min(max(len(lanes["markings_y_m"]), 2), 9)
            lanes["markings_y_m"] = [15.0 + 3.75 * i for i in range(n)]
            if isinstance(lanes.get("ego_lane"), int):
                lanes["ego_lane"] = lane = min(lanes["ego_lane"], n - 2)
                if isinstance(obs.get("ego"), dict):  # the ego in its lane
                    obs["ego"]["y_m"] = 15.0 + 3.75 * (lane + 0.5)
        if isinstance(obs.get("surrounding"), list):
            seen: set[str] = set()
            kept = []
            for v in obs["surrounding"]:
                slot = v.get("slot") if isinstance(v, dict) else None
                if slot not in seen:
                    seen.add(str(slot))
                    kept.append(v)
            obs["surrounding"] = [v for v in kept if _place(v, obs)]
    return case


#: Lane offset and x offset from the ego [m] of a vehicle in each slot (see repair).
_SLOT_PLACES: dict[str, tuple[int, float]] = {
    "preceding": (0, 70.0), "following": (0, -70.0), "left_preceding": (-1, 70.0), "left_alongside": (-1, 0.0),
    "left_following": (-1, -70.0), "right_preceding": (1, 70.0), "right_alongside": (1, 0.0),
    "right_following": (1, -70.0),
}


def _place(v: Any, obs: dict[str, Any]) -> bool:
    """Put a generated vehicle where its slot says; False when its slot's lane does not exist."""
    lanes, ego = obs.get("lanes"), obs.get("ego")
    if not (isinstance(v, dict) and v.get("slot") in _SLOT_PLACES and isinstance(lanes, dict)
            and isinstance(lanes.get("markings_y_m"), list) and isinstance(lanes.get("ego_lane"), int)
            and isinstance(ego, dict) and isinstance(ego.get("x_m"), int | float)):
        return True  # left as generated: the schema-level errors are what the case tests
    offset, dx = _SLOT_PLACES[v["slot"]]
    lane = lanes["ego_lane"] + offset
    if not 0 <= lane < len(lanes["markings_y_m"]) - 1:
        return False
    v["y_m"], v["x_m"] = 15.0 + 3.75 * (lane + 0.5), ego["x_m"] + dx
    return True


def test_every_operation_is_exercised(api_schema: schemathesis.BaseSchema) -> None:
    labels = {result.ok().label for result in api_schema.get_all_operations()}
    assert labels == set(OPERATIONS), f"update OPERATIONS: the document has {sorted(labels)}"


@pytest.mark.parametrize(("label", "mode", "repaired"), CASES)
def test_api_conforms_to_its_openapi_document(api_schema: schemathesis.BaseSchema, label: str,
                                              mode: GenerationMode, repaired: bool) -> None:
    # schemathesis' own pytest plugin (from_fixture) does not run on pytest 9: drive hypothesis directly.
    operation = api_schema.find_operation_by_label(label)
    assert operation is not None, label
    generated: list[int] = []
    ok: list[int] = []

    strategy = operation.as_strategy(generation_mode=mode)

    @given(case=strategy.map(repair) if repaired else strategy)
    @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case: schemathesis.Case) -> None:
        generated.append(1)
        response = case.call_and_validate(checks=CHECKS)
        count(f"schemathesis responses {response.status_code // 100}xx")
        if response.status_code == 200:
            ok.append(1)

    run()
    count("schemathesis cases generated", len(generated))
    assert generated, f"no case generated for {label} ({mode.value})"
    if repaired:
        assert ok, f"no repaired case of {label} was answered 200: the repair no longer makes valid bodies"
