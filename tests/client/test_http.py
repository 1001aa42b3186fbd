"""The typed clients against ``httpx.MockTransport``: retries, error tree, timeouts, bodies."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from client.http import (
    API_KEY_HEADER,
    ApiError,
    AsyncHighwayClient,
    BadRequest,
    CallInfo,
    ClientError,
    ConnectionFailed,
    Forbidden,
    HighwayClient,
    HighwayError,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    RequestTimeout,
    ResponseInvalid,
    RetryPolicy,
    ServerError,
    ServiceUnavailable,
    TransportError,
    Unauthorized,
    ValidationFailed,
)
from client.models import Action, DecideResponse, Observation, PlanResponse, SafetyCheckResponse

NO_JITTER = RetryPolicy(max_retries=3, backoff_base_s=0.1, backoff_max_s=2.0, jitter=0.0)


class Recorder:
    """A MockTransport handler that replays a script of answers and records the requests."""

    def __init__(self, *script: httpx.Response | Exception) -> None:
        self.script = list(script)
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        item = self.script.pop(0) if len(self.script) > 1 else self.script[0]
        if isinstance(item, Exception):
            raise item
        return item


def sync_client(handler: Recorder, **kwargs: Any) -> tuple[HighwayClient, list[float]]:
    slept: list[float] = []
    kwargs.setdefault("retry", NO_JITTER)
    client = HighwayClient("http://planner.test", transport=httpx.MockTransport(handler),
                           sleep=slept.append, **kwargs)
    return client, slept


def async_client(handler: Recorder, **kwargs: Any) -> tuple[AsyncHighwayClient, list[float]]:
    slept: list[float] = []

    async def sleep(delay_s: float) -> None:
        slept.append(delay_s)

    kwargs.setdefault("retry", NO_JITTER)
    client = AsyncHighwayClient("http://planner.test", transport=httpx.MockTransport(handler),
                                sleep=sleep, **kwargs)
    return client, slept


def connect_error() -> httpx.ConnectError:
    return httpx.ConnectError("[Errno 111] Connection refused")


# ----------------------------------------------------------------------- success paths


def test_decide_sends_the_contract_body_and_parses_the_answer(observation: Observation,
                                                              decide_body: dict[str, Any]) -> None:
    rec = Recorder(httpx.Response(200, json=decide_body))
    client, _ = sync_client(rec)
    with client:
        out = client.decide(observation)
    assert isinstance(out, DecideResponse)
    assert out.action is Action.LLC and out.q_values[Action.LK] == pytest.approx(1.0)
    (req,) = rec.requests
    assert req.method == "POST" and req.url.path == "/decide"
    assert req.headers["content-type"] == "application/json"
    sent = json.loads(req.content)
    assert Observation.model_validate(sent["observation"]) == observation
    assert API_KEY_HEADER.lower() not in {k.lower() for k in req.headers}


def test_plan_omits_a_missing_action_and_sends_a_given_one(observation: Observation,
                                                           plan_body: dict[str, Any]) -> None:
    rec = Recorder(httpx.Response(200, json=plan_body))
    client, _ = sync_client(rec)
    out = client.plan(observation)
    assert isinstance(out, PlanResponse) and len(out.waypoints) == 3
    client.plan(observation, Action.RLC)
    first, second = (json.loads(r.content) for r in rec.requests)
    assert "action" not in first
    assert second["action"] == "RLC"
    assert rec.requests[0].url.path == "/plan"


def test_safety_check_path_and_body(observation: Observation, safety_body: dict[str, Any]) -> None:
    rec = Recorder(httpx.Response(200, json=safety_body))
    client, _ = sync_client(rec)
    out = client.safety_check(observation, Action.LLC)
    assert isinstance(out, SafetyCheckResponse) and out.agreed
    assert rec.requests[0].url.path == "/safety-check"
    assert json.loads(rec.requests[0].content)["proposed_action"] == "LLC"


def test_api_key_header_is_sent_and_not_shown_in_repr(observation: Observation,
                                                      decide_body: dict[str, Any]) -> None:
    rec = Recorder(httpx.Response(200, json=decide_body))
    client, _ = sync_client(rec, api_key="s3cret-key")
    client.decide(observation)
    assert rec.requests[0].headers[API_KEY_HEADER] == "s3cret-key"
    assert "s3cret" not in repr(client)
    with pytest.raises(ValueError, match="api_key"):
        HighwayClient(api_key="")


def test_a_passed_in_httpx_client_is_used_untouched_and_not_closed(decide_body: dict[str, Any],
                                                                   observation: Observation) -> None:
    rec = Recorder(httpx.Response(200, json=decide_body))
    http = httpx.Client(base_url="http://other.test", transport=httpx.MockTransport(rec))
    with HighwayClient(http_client=http, api_key="k") as client:
        client.decide(observation)
    assert rec.requests[0].url.host == "other.test"
    assert rec.requests[0].headers[API_KEY_HEADER] == "k"
    assert API_KEY_HEADER not in http.headers  # our headers go per request
    assert not http.is_closed
    http.close()
    with pytest.raises(ValueError, match="not both"):
        HighwayClient(http_client=http, transport=httpx.MockTransport(rec))


def test_healthz_and_readyz() -> None:
    rec = Recorder(httpx.Response(200, json={"status": "ok"}),
                   httpx.Response(503, json={"status": "loading", "checks": {"policy": False}}),
                   httpx.Response(200, json={"status": "ready"}))
    client, _ = sync_client(rec)
    assert client.healthz() == {"status": "ok"}
    not_ready = client.readyz()
    assert not not_ready.ready and not_ready.status_code == 503 and not_ready.body["checks"] == {"policy": False}
    assert client.readyz().ready
    assert [r.url.path for r in rec.requests] == ["/healthz", "/readyz", "/readyz"]


def test_readyz_raises_on_other_errors() -> None:
    client, _ = sync_client(Recorder(httpx.Response(401, json={"code": "unauthorized", "detail": "no key"})))
    with pytest.raises(Unauthorized):
        client.readyz()


# ----------------------------------------------------------------------- retries


@pytest.mark.parametrize("failure", [connect_error, lambda: httpx.ConnectTimeout("connect timed out")])
def test_connection_errors_are_retried_with_exponential_backoff(failure: Any, observation: Observation,
                                                                decide_body: dict[str, Any]) -> None:
    rec = Recorder(failure(), failure(), failure(), httpx.Response(200, json=decide_body))
    calls: list[CallInfo] = []
    client, slept = sync_client(rec, on_call=calls.append)
    assert client.decide(observation).action is Action.LLC
    assert len(rec.requests) == 4
    assert slept == pytest.approx([0.1, 0.2, 0.4])
    (info,) = calls
    assert info.endpoint == "/decide" and info.attempts == 4 and info.ok and info.status_code == 200
    assert info.latency_s >= 0.0


def test_retries_give_up_with_connection_failed_wrapping_the_httpx_error(observation: Observation) -> None:
    rec = Recorder(connect_error())
    calls: list[CallInfo] = []
    client, slept = sync_client(rec, retry=RetryPolicy(max_retries=2, backoff_base_s=0.5, jitter=0.0),
                                on_call=calls.append)
    with pytest.raises(ConnectionFailed) as err:
        client.decide(observation)
    assert len(rec.requests) == 3 and err.value.attempts == 3
    assert slept == pytest.approx([0.5, 1.0])
    assert isinstance(err.value.__cause__, httpx.ConnectError)
    assert isinstance(err.value, TransportError) and isinstance(err.value, HighwayError)
    assert err.value.method == "POST" and err.value.url == "http://planner.test/decide"
    assert calls[0].status_code is None and not calls[0].ok and calls[0].attempts == 3


def test_max_retries_zero_disables_retrying(observation: Observation) -> None:
    rec = Recorder(connect_error())
    client, slept = sync_client(rec, retry=RetryPolicy(max_retries=0))
    with pytest.raises(ConnectionFailed):
        client.decide(observation)
    assert len(rec.requests) == 1 and slept == []


@pytest.mark.parametrize("failure, kind", [
    (httpx.ReadTimeout("read timed out"), RequestTimeout),
    (httpx.WriteTimeout("write timed out"), RequestTimeout),
    (httpx.PoolTimeout("no free connection"), RequestTimeout),
    (httpx.RemoteProtocolError("Server disconnected without sending a response."), TransportError),
    (httpx.ReadError("connection reset"), TransportError),
])
def test_timeouts_and_broken_connections_are_wrapped_and_not_retried(failure: Exception, kind: type,
                                                                     observation: Observation) -> None:
    rec = Recorder(failure)
    client, slept = sync_client(rec)
    with pytest.raises(kind) as err:
        client.plan(observation)
    assert type(err.value) is kind  # not ConnectionFailed: the request may have been processed
    assert err.value.__cause__ is failure
    assert len(rec.requests) == 1 and slept == []


def test_backoff_schedule_is_capped_and_jitter_stays_in_bounds() -> None:
    policy = RetryPolicy(max_retries=10, backoff_base_s=0.25, backoff_max_s=1.0, jitter=0.0)
    assert [policy.delay_s(n) for n in range(1, 6)] == pytest.approx([0.25, 0.5, 1.0, 1.0, 1.0])
    jittered = RetryPolicy(backoff_base_s=1.0, backoff_max_s=8.0, jitter=0.5)
    delays = [jittered.delay_s(3) for _ in range(200)]
    assert all(2.0 <= d <= 4.0 for d in delays) and len(set(delays)) > 1
    for bad in ({"max_retries": -1}, {"backoff_base_s": -0.1}, {"jitter": 1.0}):
        with pytest.raises(ValueError):
            RetryPolicy(**bad)
    with pytest.raises(ValueError):
        policy.delay_s(0)


# ----------------------------------------------------------------------- HTTP errors

STATUS_CLASSES = [
    (400, BadRequest), (401, Unauthorized), (403, Forbidden), (404, NotFound), (413, PayloadTooLarge),
    (422, ValidationFailed), (429, RateLimited), (409, ClientError), (500, ServerError),
    (502, ServerError), (503, ServiceUnavailable), (504, ServerError),
]


@pytest.mark.parametrize("status, cls", STATUS_CLASSES)
def test_http_errors_map_to_the_tree_carry_code_and_detail_and_are_not_retried(
        status: int, cls: type[ApiError], observation: Observation) -> None:
    body = {"code": f"code_{status}", "detail": f"what went wrong ({status})"}
    rec = Recorder(httpx.Response(status, json=body))
    client, slept = sync_client(rec)
    with pytest.raises(cls) as err:
        client.decide(observation)
    assert type(err.value) is cls
    assert err.value.status_code == status
    assert err.value.code == f"code_{status}" and err.value.detail == f"what went wrong ({status})"
    assert err.value.response.status_code == status
    assert f"{status} code_{status}" in str(err.value)
    assert isinstance(err.value, ClientError if status < 500 else ServerError)
    assert len(rec.requests) == 1 and slept == []


def test_validation_failed_exposes_the_field_errors(observation: Observation) -> None:
    detail = [{"field": "observation.ego.vx_mps", "reason": "Input should be a finite number",
               "type": "finite_number"},
              {"field": "action", "reason": "Input should be 'LLC', 'RLC' or 'LK'", "type": "enum"}]
    client, _ = sync_client(Recorder(httpx.Response(422, json={"code": "validation_error", "detail": detail})))
    with pytest.raises(ValidationFailed) as err:
        client.decide(observation)
    assert err.value.code == "validation_error"
    assert err.value.errors == detail
    assert ("observation.ego.vx_mps: Input should be a finite number; action: Input should be"
            in str(err.value))


def test_plain_fastapi_validation_items_are_rendered_too(observation: Observation) -> None:
    detail = [{"loc": ["body", "observation"], "msg": "Field required", "type": "missing"}]
    client, _ = sync_client(Recorder(httpx.Response(422, json={"detail": detail})))
    with pytest.raises(ValidationFailed) as err:
        client.decide(observation)
    assert err.value.code == "http_422"  # no code in the body
    assert "body.observation: Field required" in str(err.value)


def test_a_non_json_error_body_still_gives_a_clear_error(observation: Observation) -> None:
    client, _ = sync_client(Recorder(httpx.Response(502, text="<html>Bad Gateway</html>")))
    with pytest.raises(ServerError) as err:
        client.decide(observation)
    assert err.value.code == "http_502" and "Bad Gateway" in err.value.detail


def test_an_invalid_success_body_raises_response_invalid(observation: Observation,
                                                         decide_body: dict[str, Any]) -> None:
    broken = dict(decide_body, action="JUMP")
    client, _ = sync_client(Recorder(httpx.Response(200, json=broken), httpx.Response(200, text="not json")))
    with pytest.raises(ResponseInvalid) as err:
        client.decide(observation)
    assert err.value.__cause__ is not None and "DecideResponse" in str(err.value)
    with pytest.raises(ResponseInvalid):
        client.healthz()


# ----------------------------------------------------------------------- async


async def test_async_retries_then_succeeds(observation: Observation, safety_body: dict[str, Any]) -> None:
    rec = Recorder(connect_error(), connect_error(), httpx.Response(200, json=safety_body))
    client, slept = async_client(rec)
    async with client:
        out = await client.safety_check(observation, Action.LLC)
    assert out.executed_action is Action.LLC
    assert len(rec.requests) == 3 and slept == pytest.approx([0.1, 0.2])


async def test_async_gives_up_and_wraps(observation: Observation) -> None:
    rec = Recorder(connect_error())
    client, slept = async_client(rec, retry=RetryPolicy(max_retries=1, backoff_base_s=0.05, jitter=0.0))
    with pytest.raises(ConnectionFailed) as err:
        await client.decide(observation)
    assert err.value.attempts == 2 and len(rec.requests) == 2 and slept == pytest.approx([0.05])
    assert isinstance(err.value.__cause__, httpx.ConnectError)
    await client.aclose()


@pytest.mark.parametrize("status, cls", [(401, Unauthorized), (422, ValidationFailed), (503, ServiceUnavailable)])
async def test_async_http_errors_are_mapped_and_not_retried(status: int, cls: type[ApiError],
                                                            observation: Observation) -> None:
    rec = Recorder(httpx.Response(status, json={"code": "c", "detail": "d"}))
    client, slept = async_client(rec, api_key="k")
    with pytest.raises(cls) as err:
        await client.plan(observation, Action.LK)
    assert err.value.code == "c" and err.value.detail == "d"
    assert len(rec.requests) == 1 and slept == []
    assert rec.requests[0].headers[API_KEY_HEADER] == "k"


async def test_async_read_timeout_is_wrapped_and_not_retried(observation: Observation) -> None:
    failure = httpx.ReadTimeout("read timed out")
    rec = Recorder(failure)
    client, slept = async_client(rec)
    with pytest.raises(RequestTimeout) as err:
        await client.decide(observation)
    assert err.value.__cause__ is failure and len(rec.requests) == 1 and slept == []


async def test_async_health_and_readiness() -> None:
    rec = Recorder(httpx.Response(200, json={"status": "ok"}), httpx.Response(503, json={"status": "degraded"}))
    client, _ = async_client(rec)
    assert await client.healthz() == {"status": "ok"}
    assert not (await client.readyz()).ready


def test_timeout_argument_is_validated() -> None:
    with pytest.raises(ValueError, match="timeout"):
        HighwayClient(timeout=0)
    client = HighwayClient(timeout=1.5)
    assert client._http.timeout.read == pytest.approx(1.5)  # noqa: SLF001 - checking the wiring
    client.close()


def test_a_transport_of_the_wrong_kind_is_refused_clearly() -> None:
    async def app(scope: Any, receive: Any, send: Any) -> None:  # pragma: no cover - never called
        raise AssertionError

    with pytest.raises(ValueError, match="AsyncHighwayClient"):
        HighwayClient(transport=httpx.ASGITransport(app=app))
    with pytest.raises(ValueError, match="HighwayClient"):
        AsyncHighwayClient(transport=httpx.HTTPTransport())


def test_the_client_imports_nothing_of_the_project_nor_heavy_libraries() -> None:
    import subprocess
    import sys

    code = ("import sys, client, client.http; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('sim', 'service', 'tests', 'numpy', 'torch', 'fastapi', 'starlette', 'faiss', 'redis')); "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == ""
