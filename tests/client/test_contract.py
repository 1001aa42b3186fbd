"""The clients against the real app, in process: ``ASGITransport(app=create_app(settings))``.

The app runs its real lifespan (shipped policy checkpoint, a knowledge base built here
from a small synthetic recording, the deterministic ``none`` LLM backend), so every
answer is the service's own, parsed by the client's models.
"""

from __future__ import annotations

import os
import socket
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

os.environ.setdefault("OMP_NUM_THREADS", "1")

pytest.importorskip("fastapi")
app_module = pytest.importorskip("service.app", reason="the service is not installed")

from fastapi import FastAPI  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from client.http import (  # noqa: E402
    AsyncHighwayClient,
    CallInfo,
    HighwayClient,
    PayloadTooLarge,
    Unauthorized,
    ValidationFailed,
)
from client.models import (  # noqa: E402
    ACTION_ORDER,
    SLOT_LANE_TOLERANCE_M,
    SLOT_X_TOLERANCE_M,
    Action,
    DecideResponse,
    EgoState,
    Observation,
    PlanResponse,
    PlanSource,
    RetrievedNeighbour,
    SafetyCheckResponse,
    Slot,
    SurroundingVehicle,
    Timing,
    Waypoint,
)
from service.settings import Settings  # noqa: E402

API_KEY = "contract-test-key"

#: Where a vehicle in each slot may be in the ``observation`` fixture's scene (ego at x 120 m,
#: 4.5 m long, in lane 1; lanes 0, 1 and 2 between the markings 19.2, 23.2, 27.0 and 30.9 m).
IN_SLOT: dict[Slot, tuple[float, float]] = {
    Slot.PRECEDING: (160.0, 25.1), Slot.FOLLOWING: (80.0, 25.1),
    Slot.LEFT_PRECEDING: (150.0, 21.2), Slot.LEFT_ALONGSIDE: (122.0, 21.2), Slot.LEFT_FOLLOWING: (90.0, 21.2),
    Slot.RIGHT_PRECEDING: (150.0, 29.0), Slot.RIGHT_ALONGSIDE: (118.0, 29.0), Slot.RIGHT_FOLLOWING: (90.0, 29.0),
}


@pytest.fixture(scope="module")
def kb_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A knowledge base built from the retrieval tests' synthetic recording (lane changes included)."""
    from sim.data.highd import read_recording
    from tests.synth_recording import write_synthetic_recording
    from training.kb import build_knowledge_base

    root = tmp_path_factory.mktemp("contract")
    rec = read_recording(write_synthetic_recording(root / "rec"), 1)
    return build_knowledge_base([rec], progress=False).save(root / "kb")


def _closed_port_redis_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"redis://127.0.0.1:{s.getsockname()[1]}/0"


def _settings(kb_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {"kb_dir": kb_dir, "llm_backend": "none", "cache_enabled": False,
                              "api_key": API_KEY}
    values.update(overrides)
    return Settings(**values)


async def _started(app: FastAPI) -> AsyncIterator[FastAPI]:
    async with app.router.lifespan_context(app):  # what uvicorn runs around serving
        yield app


@pytest.fixture
async def app(kb_dir: Path) -> AsyncIterator[FastAPI]:
    async for a in _started(app_module.create_app(_settings(kb_dir))):
        yield a


@pytest.fixture
async def client(app: FastAPI) -> AsyncIterator[AsyncHighwayClient]:
    async with AsyncHighwayClient.for_asgi_app(app, api_key=API_KEY) as c:
        yield c


# ----------------------------------------------------------------------- async, in process


async def test_health_and_readiness(client: AsyncHighwayClient) -> None:
    assert await client.healthz() == {"status": "ok"}
    ready = await client.readyz()
    assert ready.ready and ready.status_code == 200
    assert ready.body["status"] == "ready" and ready.body["parts"]["redis"] == "disabled"


async def test_decide_plan_and_safety_check_parse_into_the_contract(client: AsyncHighwayClient,
                                                                     observation: Observation) -> None:
    calls: list[CallInfo] = []
    client._on_call = calls.append  # noqa: SLF001 - record this test's calls only
    decision = await client.decide(observation)
    assert isinstance(decision, DecideResponse)
    assert set(decision.q_values) == set(ACTION_ORDER)
    allowed = {a: q for a, q in decision.q_values.items() if a not in decision.masked}
    assert decision.action is max(allowed, key=allowed.__getitem__)  # greedy over unmasked actions

    plan = await client.plan(observation, Action.LLC)
    assert isinstance(plan, PlanResponse) and plan.action is Action.LLC
    assert plan.source is PlanSource.RETRIEVAL  # backend "none": labelled as such, never as an LLM
    xs = [w.x_m for w in plan.waypoints]
    assert xs == sorted(xs) and xs[0] > observation.ego.x_m  # forward progress
    assert plan.waypoints[-1].y_m < observation.ego.y_m  # a left lane change decreases y
    assert plan.neighbours and plan.validation.passed

    by_policy = await client.plan(observation)  # no action: the policy's
    assert by_policy.action is decision.action

    keep = await client.safety_check(observation, Action.LK)
    assert isinstance(keep, SafetyCheckResponse)
    assert keep.fast_path and keep.executed_action is Action.LK and keep.proposed_action is Action.LK

    assert [c.endpoint for c in calls] == ["/decide", "/plan", "/plan", "/safety-check"]
    assert all(c.ok and c.status_code == 200 and c.attempts == 1 and c.latency_s > 0 for c in calls)


async def test_missing_or_wrong_api_key_is_unauthorized(app: FastAPI, observation: Observation) -> None:
    for key in (None, "wrong-key"):
        async with AsyncHighwayClient.for_asgi_app(app, api_key=key) as anonymous:
            with pytest.raises(Unauthorized) as err:
                await anonymous.decide(observation)
            assert err.value.status_code == 401 and err.value.code == "unauthorized"
            assert API_KEY not in str(err.value)
            assert await anonymous.healthz() == {"status": "ok"}  # operations stay open


async def test_a_body_the_server_refuses_raises_validation_failed_naming_the_field(
        client: AsyncHighwayClient, observation: Observation) -> None:
    # model_copy skips validation: the only way to make the client send what the contract forbids.
    bad_ego = observation.ego.model_copy(update={"vx_mps": -5.0})
    bad = observation.model_copy(update={"ego": bad_ego})
    with pytest.raises(ValidationFailed) as err:
        await client.decide(bad)
    assert err.value.status_code == 422 and err.value.code == "validation_error"
    assert [e["field"] for e in err.value.errors] == ["observation.ego.vx_mps"]
    assert "observation.ego.vx_mps" in str(err.value)


@pytest.mark.parametrize("answer", [
    lambda: Waypoint(t_s=1.0, x_m=float("nan"), y_m=25.0),
    lambda: Timing(total_ms=1.0, stages_ms={"planner": float("inf")}),
    lambda: DecideResponse(action=Action.LK, q_values={Action.LK: float("nan")}, model_version="v",
                           timing=Timing(total_ms=1.0)),
    lambda: RetrievedNeighbour(distance=float("-inf"), maneuver=Action.LK, future_dx_m=[30.0], future_dy_m=[0.0],
                               source="1/2/3"),
], ids=["waypoint", "timing", "q-value", "neighbour"])
def test_answers_refuse_non_finite_numbers(answer: Any) -> None:
    # pydantic would write them as null, where the contract says number
    with pytest.raises(ValidationError, match="finite number"):
        answer()


async def test_an_oversized_body_raises_payload_too_large(kb_dir: Path, observation: Observation) -> None:
    crowded = observation.model_copy(update={"surrounding": [
        SurroundingVehicle(slot=slot, x_m=x, y_m=y, vx_mps=28.0) for slot, (x, y) in IN_SLOT.items()]})
    assert len(crowded.model_dump_json()) > 1024
    async for app in _started(app_module.create_app(_settings(kb_dir, max_body_bytes=1024))):
        async with AsyncHighwayClient.for_asgi_app(app, api_key=API_KEY) as c:
            with pytest.raises(PayloadTooLarge) as err:
                await c.decide(crowded)
            assert err.value.status_code == 413 and err.value.code == "payload_too_large"
            assert (await c.decide(observation)).action in ACTION_ORDER  # a small body still passes


async def test_redis_down_reads_as_not_ready_while_planning_goes_on(kb_dir: Path,
                                                                     observation: Observation) -> None:
    settings = _settings(kb_dir, cache_enabled=True, redis_url=_closed_port_redis_url(), redis_timeout_s=0.05)
    async for app in _started(app_module.create_app(settings)):
        async with AsyncHighwayClient.for_asgi_app(app, api_key=API_KEY) as c:
            ready = await c.readyz()  # 503 is an answer here, not an exception
            assert not ready.ready and ready.status_code == 503
            assert ready.body["status"] == "degraded" and "redis" in ready.body["down"]
            plan = await c.plan(observation, Action.LK)
            assert plan.cache.value == "bypass" and len(plan.waypoints) == 3


# ----------------------------------------------------------------------- sync, in process


@pytest.fixture
def sync_client(kb_dir: Path) -> Iterator[HighwayClient]:
    # Starlette's TestClient is an httpx.Client that runs the app (and its lifespan) in process.
    with TestClient(app_module.create_app(_settings(kb_dir))) as http:
        with HighwayClient(http_client=http, api_key=API_KEY) as c:
            yield c


def test_sync_client_contract(sync_client: HighwayClient, observation: Observation) -> None:
    assert sync_client.healthz() == {"status": "ok"}
    assert sync_client.readyz().ready
    decision = sync_client.decide(observation)
    assert decision.action in ACTION_ORDER
    plan = sync_client.plan(observation, Action.RLC)
    assert plan.action is Action.RLC and plan.waypoints[-1].y_m > observation.ego.y_m
    check = sync_client.safety_check(observation, Action.RLC)
    assert check.proposed_action is Action.RLC
    assert check.executed_action in (Action.RLC, Action.LK)
    assert check.agreed == (check.executed_action is Action.RLC)


def test_sync_client_errors(sync_client: HighwayClient, observation: Observation) -> None:
    bad = observation.model_copy(update={"ego": EgoState.model_construct(
        **{**observation.ego.model_dump(), "ay_mps2": float("nan")})})
    with pytest.raises(ValidationFailed) as err:
        sync_client.plan(bad)
    assert err.value.errors and err.value.errors[0]["field"] == "observation.ego.ay_mps2"


# ----------------------------------------------------------------------- the contract's slot rules


def _with_one(observation: Observation, slot: Slot, x_m: float, y_m: float) -> dict[str, Any]:
    body = observation.model_dump(mode="json")
    body["surrounding"] = [{"slot": slot.value, "x_m": x_m, "y_m": y_m, "vx_mps": 28.0}]
    return body


def test_a_vehicle_where_its_slot_says_is_accepted(observation: Observation) -> None:
    body = observation.model_dump(mode="json")
    body["surrounding"] = [{"slot": s.value, "x_m": x, "y_m": y, "vx_mps": 28.0} for s, (x, y) in IN_SLOT.items()]
    assert len(Observation.model_validate(body).surrounding) == 8


@pytest.mark.parametrize(("slot", "x_m", "y_m", "field", "words"), [
    (Slot.PRECEDING, 70.0, 25.1, "x_m", "ahead of the ego's centre"),  # 50 m behind (issue 19)
    (Slot.FOLLOWING, 160.0, 25.1, "x_m", "behind the ego's centre"),
    (Slot.LEFT_PRECEDING, 150.0, 29.0, "y_m", "lie in lane 0"),  # in the right lane (issue 19)
    (Slot.RIGHT_FOLLOWING, 90.0, 21.2, "y_m", "lie in lane 2"),
    (Slot.PRECEDING, 160.0, 21.2, "y_m", "lie in lane 1"),
    (Slot.LEFT_ALONGSIDE, 150.0, 21.2, "x_m", "beside the ego's box"),
    (Slot.LEFT_PRECEDING, 122.0, 21.2, "x_m", "clear ahead of the ego's box"),  # alongside, not ahead
    (Slot.RIGHT_FOLLOWING, 118.0, 29.0, "x_m", "clear behind the ego's box"),
])
def test_a_vehicle_elsewhere_than_its_slot_is_refused_naming_the_field(
        observation: Observation, slot: Slot, x_m: float, y_m: float, field: str, words: str) -> None:
    with pytest.raises(ValidationError) as err:
        Observation.model_validate(_with_one(observation, slot, x_m, y_m))
    (e,) = err.value.errors()
    assert e["loc"] == ("surrounding", 0, field) and e["type"] == "slot_incoherent", e
    assert words in e["msg"], e["msg"]


def test_slot_boundaries_hold_up_to_the_tolerances(observation: Observation) -> None:
    half, tol, lane_tol = 4.5, SLOT_X_TOLERANCE_M, SLOT_LANE_TOLERANCE_M  # half: both vehicles 4.5 m long
    # (slot, x, y on the boundary plus the tolerance, the direction [m] in which x leaves the slot)
    edges = [(Slot.PRECEDING, 120.0 - tol, 25.1, -1.0), (Slot.FOLLOWING, 120.0 + tol, 25.1, 1.0),
             (Slot.LEFT_PRECEDING, 120.0 + half - tol, 21.2, -1.0),
             (Slot.RIGHT_FOLLOWING, 120.0 - half + tol, 29.0, 1.0),
             (Slot.LEFT_ALONGSIDE, 120.0 + half + tol, 23.2 + lane_tol, 1.0),
             (Slot.RIGHT_ALONGSIDE, 120.0 - half - tol, 27.0 - lane_tol, -1.0)]
    for slot, x, y, out in edges:
        Observation.model_validate(_with_one(observation, slot, x, y))
        with pytest.raises(ValidationError, match="x_m"):  # a centimetre further
            Observation.model_validate(_with_one(observation, slot, x + 0.01 * out, y))
    with pytest.raises(ValidationError, match="y_m"):
        Observation.model_validate(_with_one(observation, Slot.LEFT_ALONGSIDE, 120.0, 23.2 + lane_tol + 0.01))


def test_a_side_slot_needs_a_lane_on_that_side(observation: Observation) -> None:
    body = _with_one(observation, Slot.LEFT_FOLLOWING, 90.0, 21.2)
    body["ego"]["y_m"], body["lanes"]["ego_lane"] = 21.2, 0
    with pytest.raises(ValidationError) as err:
        Observation.model_validate(body)
    (e,) = err.value.errors()
    assert e["loc"] == ("surrounding", 0, "slot") and "leftmost lane" in e["msg"], e
